"""A free-floating parallel-jaw gripper in a PyBullet world (the robot of the grasping task).

The hand is a URDF built from ``GripperGeometry`` (palm and two prismatic fingers, box
shapes) and is held by a fixed constraint to the world that is moved step by step, as VGN's
simulated Franka hand: the hand has mass and inertia and collides with the table and the
objects on the way, but it needs no arm. The fingers are position-controlled with a force limit.

All poses are of the *grasp frame* (``simgen.envs.gripper_geometry``): TCP between the pads,
z the approach direction, y the closing axis. The URDF's base link frame is the grasp frame.
"""

from __future__ import annotations

import collections
import dataclasses
import os
import tempfile

import numpy as np
import pybullet

from simgen.config import ConfigError
from simgen.envs.gripper_geometry import GripperGeometry
from simgen.transforms import from_pos_quat, to_pos_quat


@dataclasses.dataclass(frozen=True)
class GripperDynamics:
    """Masses, forces and speeds of the simulated hand (SI units).

    Franka's hand: 0.73 kg, 70 N continuous grasp force (two fingers), 8 cm stroke.
    """

    hand_mass: float = 0.7
    finger_mass: float = 0.02
    #: Force limit of each finger's position motor, newtons.
    finger_force: float = 35.0
    #: Finger closing speed limit, metres per second (each finger).
    finger_speed: float = 0.1
    finger_friction: float = 1.0
    #: Torsional friction of the pads (PyBullet multiplies it with the object's, 0.002 by default:
    #: 10 gives 0.02 m, the torque a ~2 cm rubber pad patch resists per newton of grip; a point
    #: contact resists none, and pinched objects would swing out of the grasp about the closing axis).
    finger_spinning_friction: float = 10.0
    #: Force limit of the constraint that moves the hand, newtons.
    hand_force: float = 300.0
    #: A contact point counts as a touch when its distance is at most this (metres). PyBullet also
    #: reports points a few millimetres apart (positive distance, the shapes not touching); an
    #: approach aborted on those was a near miss. 0.5 mm is about one approach step (0.1 m/s at
    #: 240 Hz), so a real touch is never missed by more than a step.
    touch_distance: float = 5e-4

    def __post_init__(self) -> None:
        if not 0.0 <= self.touch_distance < 0.01:
            raise ConfigError(f"dynamics: touch_distance must lie in [0, 0.01) m, got {self.touch_distance}")


def gripper_urdf(geometry: GripperGeometry, dynamics: GripperDynamics) -> str:
    """URDF text of the hand: base link = palm (its frame is the grasp frame), two prismatic fingers.

    Finger joint ``q`` is the distance of that finger's pad from the TCP plane y = 0, so the
    opening width is ``q_left + q_right``; limits 0 .. max_opening / 2.
    """
    g, d = geometry, dynamics
    px, py, pz = g.palm_extents
    palm = g.palm_center
    fx, fy, fz = 2 * g.finger_half_extents
    fz_c = g.tip_beyond_tcp - g.finger_length / 2

    def box_link(name: str, mass: float, xyz, size, inertial_at_origin: bool = False) -> str:
        x, y, z = xyz
        ix, iy, iz = (0.0, 0.0, 0.0) if inertial_at_origin else xyz
        sx, sy, sz = size
        i = mass * (max(sx, sy, sz) ** 2) / 6  # a generous diagonal inertia keeps the fingers stable
        return f"""
  <link name="{name}">
    <inertial><origin xyz="{ix} {iy} {iz}"/><mass value="{mass}"/>
      <inertia ixx="{i}" ixy="0" ixz="0" iyy="{i}" iyz="0" izz="{i}"/></inertial>
    <collision><origin xyz="{x} {y} {z}"/><geometry><box size="{sx} {sy} {sz}"/></geometry></collision>
  </link>"""

    def finger_joint(name: str, side: int) -> str:
        return f"""
  <joint name="{name}_joint" type="prismatic">
    <parent link="palm"/><child link="{name}"/>
    <origin xyz="0 0 0"/><axis xyz="0 {side} 0"/>
    <limit lower="0" upper="{g.max_opening / 2}" effort="{d.finger_force}" velocity="{d.finger_speed}"/>
  </joint>"""

    # PyBullet reports a base's pose as its inertial frame: the palm's is put at the TCP so that the
    # base pose *is* the grasp frame. Each finger link's frame sits at the TCP too; its box is
    # offset so that q is the pad's distance.
    return f"""<?xml version="1.0"?>
<robot name="parallel_jaw_gripper">{box_link("palm", d.hand_mass, palm, (px, py, pz), inertial_at_origin=True)}
{box_link("finger_left", d.finger_mass, (0.0, fy / 2, fz_c), (fx, fy, fz))}
{box_link("finger_right", d.finger_mass, (0.0, -fy / 2, fz_c), (fx, fy, fz))}
{finger_joint("finger_left", 1)}{finger_joint("finger_right", -1)}
</robot>
"""


class Gripper:
    """The hand in one PyBullet client. Methods step the simulation themselves where they move."""

    LEFT, RIGHT = 0, 1  # joint indices

    def __init__(self, client, geometry: GripperGeometry, dynamics: GripperDynamics,
                 park_pose: np.ndarray):
        self.client = client
        self.geometry = geometry
        self.dynamics = dynamics
        self.park_pose = np.asarray(park_pose, float)
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="simgen_gripper_")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(gripper_urdf(geometry, dynamics))
            pos, quat = to_pos_quat(self.park_pose)
            self.body = client.loadURDF(path, pos, quat, flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
        finally:
            os.unlink(path)
        for link in (-1, self.LEFT, self.RIGHT):
            client.changeDynamics(self.body, link, lateralFriction=dynamics.finger_friction,
                                  spinningFriction=dynamics.finger_spinning_friction, rollingFriction=0.0)
        # The fingers may touch each other when fully closed; the palm never touches a finger.
        client.setCollisionFilterPair(self.body, self.body, self.LEFT, self.RIGHT, 0)
        self.constraint = client.createConstraint(self.body, -1, -1, -1, pybullet.JOINT_FIXED, [0, 0, 0],
                                                  [0, 0, 0], pos, childFrameOrientation=quat)
        self._target = self.park_pose.copy()
        self.last_contact: int | None = None
        self.set_opening(geometry.max_opening)

    # -- pose -------------------------------------------------------------------------------
    def pose(self) -> np.ndarray:
        """(4, 4) grasp frame -> world, as simulated."""
        pos, quat = self.client.getBasePositionAndOrientation(self.body)
        return from_pos_quat(pos, quat)

    def teleport(self, grasp_to_world: np.ndarray, opening: float) -> None:
        """Put the hand at a pose with the fingers at ``opening`` without simulating the way there."""
        pos, quat = to_pos_quat(grasp_to_world)
        self.client.resetBasePositionAndOrientation(self.body, pos, quat)
        self.client.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0])
        self._target = np.asarray(grasp_to_world, float).copy()
        self._hold(self._target)
        self.set_opening(opening)

    def park(self) -> None:
        self.teleport(self.park_pose, self.geometry.max_opening)

    def _hold(self, grasp_to_world: np.ndarray, quat=None) -> None:
        """Move the constraint's target to ``grasp_to_world`` (``quat``: its orientation, when known)."""
        if quat is None:
            pos, quat = to_pos_quat(grasp_to_world)
        else:
            pos = grasp_to_world[:3, 3]
        self.client.changeConstraint(self.constraint, jointChildPivot=pos, jointChildFrameOrientation=quat,
                                     maxForce=self.dynamics.hand_force)

    def move_linear(self, target: np.ndarray, speed: float, time_step: float, abort_on_contact: bool = False,
                    ignore_bodies: frozenset[int] = frozenset()) -> bool:
        """Move the constraint target in a straight line at ``speed`` (m/s) to ``target``, stepping.

        Returns False (and stops) as soon as the hand touches a body other than itself and
        ``ignore_bodies`` when ``abort_on_contact`` (``last_contact`` is that body's id); True when
        the target was reached.
        """
        self.last_contact = None
        start = self._target[:3, 3].copy()
        goal = np.asarray(target, float)[:3, 3]
        steps = max(1, int(np.ceil(np.linalg.norm(goal - start) / (speed * time_step))))
        pose = self._target.copy()
        _, quat = to_pos_quat(pose)  # the orientation stays; only the position moves
        for k in range(1, steps + 1):
            pose[:3, 3] = start + (goal - start) * k / steps
            self._hold(pose, quat)
            self.client.stepSimulation()
            if abort_on_contact:
                self.last_contact = self.touching(ignore_bodies)
                if self.last_contact is not None:
                    self._target = pose
                    return False
        self._target = pose
        return True

    # -- fingers ----------------------------------------------------------------------------
    def set_opening(self, width: float) -> None:
        """Reset both fingers to a pad distance ``width`` (no simulation) and hold them there."""
        q = float(np.clip(width, 0.0, self.geometry.max_opening)) / 2
        for joint in (self.LEFT, self.RIGHT):
            self.client.resetJointState(self.body, joint, q, 0.0)
            self._drive(joint, q)

    def _drive(self, joint: int, q: float) -> None:
        self.client.setJointMotorControl2(self.body, joint, pybullet.POSITION_CONTROL, targetPosition=q,
                                          force=self.dynamics.finger_force, maxVelocity=self.dynamics.finger_speed)

    def close(self, steps: int, stall_window: int = 0, stall_tolerance: float = 0.0) -> int:
        """Drive both fingers toward zero with the force limit and simulate at most ``steps`` steps;
        returns the steps simulated.

        With ``stall_window`` > 0 it stops early once the opening changed by at most
        ``stall_tolerance`` (m) over the last ``stall_window`` steps: the pads are on the object (or
        closed on nothing) and the motors push at their force limit, which they keep doing while
        later motions are simulated.
        """
        for joint in (self.LEFT, self.RIGHT):
            self._drive(joint, 0.0)
        self._hold(self._target)
        history = collections.deque(maxlen=stall_window + 1) if stall_window > 0 else None
        if history is not None:
            history.append(self.opening())
        for step in range(1, steps + 1):
            self.client.stepSimulation()
            if history is not None:
                history.append(self.opening())
                if len(history) == history.maxlen and abs(history[0] - history[-1]) <= stall_tolerance:
                    return step
        return steps

    def opening(self) -> float:
        """Current distance between the pads, metres."""
        return float(sum(self.client.getJointState(self.body, j)[0] for j in (self.LEFT, self.RIGHT)))

    # -- contacts ---------------------------------------------------------------------------
    def _touches(self, link: int | None = None) -> list:
        """The contact points of the hand (or of one of its links) that are touches: at a distance of
        at most ``GripperDynamics.touch_distance``, with another body."""
        points = (self.client.getContactPoints(bodyA=self.body) if link is None
                  else self.client.getContactPoints(bodyA=self.body, linkIndexA=link))
        return [c for c in points if c[2] != self.body and c[8] <= self.dynamics.touch_distance]

    def touching(self, ignore_bodies: frozenset[int] = frozenset()) -> int | None:
        """The first body (id) the hand touches (``_touches``), other than ``ignore_bodies``; else None."""
        for c in self._touches():
            if c[2] not in ignore_bodies:
                return int(c[2])
        return None

    def touching_now(self) -> int | None:
        """``touching`` after refreshing contacts without stepping (for teleported poses)."""
        self.client.performCollisionDetection()
        return self.touching()

    def bodies_between_fingers(self) -> set[int]:
        """Bodies that both fingers touch (``_touches``)."""
        left = {c[2] for c in self._touches(self.LEFT)}
        right = {c[2] for c in self._touches(self.RIGHT)}
        return left & right
