"""One episode's live world: a settled scene kept in PyBullet, the hand, and grasp attempts.

The scene is drawn and settled exactly as the dataset generator does it (``SceneGenerator.
settle_scene``: placement, a fresh physics world, the acceptance checks), then rebuilt in a new
``PhysicsWorld`` that stays alive for the episode, with the gripper added. A grasp attempt
follows VGN's protocol:

1. put the open hand at the pre-grasp pose, ``pregrasp_distance`` back along the grasp's z;
   touching anything there fails the attempt (``collision_pregrasp``);
2. approach along z to the grasp pose, simulated; touching anything on the way fails it
   (``collision_approach``);
3. close the fingers with their force limit until they stall (at most ``close_steps``); nothing
   between them fails it (``empty``);
4. lift ``lift_height`` straight up and hold; the attempt succeeds if an object is still between
   both fingers, off the table, and rose with the hand (``min_lift_fraction``), else it ``slipped``.

A grasped object is removed; objects knocked off the table (fallen below it or beyond its edge)
are removed too and reported. Then the rest settle before the scene is observed again.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from simgen.config import ConfigError
from simgen.envs.gripper import Gripper, GripperDynamics
from simgen.envs.gripper_geometry import GripperGeometry
from simgen.physics import PhysicsWorld
from simgen.recipe import PhysicsConfig, TableConfig
from simgen.scene import Scene, SceneObject
from simgen.transforms import make_transform

OUTCOME_SUCCESS = "success"
OUTCOME_COLLISION_PREGRASP = "collision_pregrasp"
OUTCOME_COLLISION_APPROACH = "collision_approach"
OUTCOME_EMPTY = "empty"
OUTCOME_SLIPPED = "slipped"
OUTCOMES = (OUTCOME_SUCCESS, OUTCOME_COLLISION_PREGRASP, OUTCOME_COLLISION_APPROACH, OUTCOME_EMPTY,
            OUTCOME_SLIPPED)


@dataclasses.dataclass(frozen=True)
class AttemptConfig:
    """The grasp attempt's motions and the success test (metres, m/s, simulation steps)."""

    pregrasp_distance: float = 0.05
    lift_height: float = 0.12
    approach_speed: float = 0.1
    lift_speed: float = 0.2
    #: The most steps the fingers close for before the lift.
    close_steps: int = 120
    #: The close stops early once the opening changed by at most ``close_stall_tolerance`` (m) over
    #: ``close_stall_window`` steps (the pads stalled on the object); 0 closes for ``close_steps``.
    close_stall_window: int = 8
    close_stall_tolerance: float = 2e-4
    hold_steps: int = 60
    #: An object counts as held when, after the lift, it is still between both fingers, off the
    #: table, and its centre of mass rose by this fraction of ``lift_height`` (a long object held
    #: near one end may swing down; it is held all the same).
    min_lift_fraction: float = 0.5
    #: Steps the scene may take to come to rest after an attempt (less if it is at rest sooner).
    max_settle_steps: int = 480
    #: Objects the attempt cannot reach are made static while the hand moves (``GraspWorld.
    #: freeze_far_objects``): those whose bounding box lies more than ``freeze_margin`` (m) from the
    #: box the hand sweeps, and that touch no object within it. They become dynamic again before
    #: the settling after the attempt. None simulates every object throughout. On 114 paired
    #: attempts of the oracle (packed and pile) 0.05 halved the env step's p95 (alone on one core
    #: 0.54 -> 0.28 s), with the same successes (110) and 4 outcomes flipped, two each way
    #: (``scripts/bench_grasp_attempt.py``, docs/grasping.md).
    freeze_margin: float | None = 0.05

    def __post_init__(self) -> None:
        if self.close_stall_window < 0 or self.close_stall_tolerance < 0:
            raise ConfigError(f"attempt: close_stall_window and close_stall_tolerance must be >= 0, got "
                              f"{self.close_stall_window} and {self.close_stall_tolerance}")
        if self.freeze_margin is not None and not (np.isfinite(self.freeze_margin) and self.freeze_margin >= 0):
            raise ConfigError(f"attempt: freeze_margin must be None or a finite distance >= 0 (m), got "
                              f"{self.freeze_margin}")


@dataclasses.dataclass
class AttemptResult:
    """What happened in one attempt.

    Attributes:
        outcome: one of ``OUTCOMES``.
        grasped_instance: id of the object lifted (removed from the scene), 0 if none.
        removed: ids removed after the attempt (the grasped one first, then knocked-off ones).
        knocked_off: ids that left the table during the attempt or the settling after it.
        opening_after_close: pad distance once the fingers closed, metres.
        collided_with: on a collision outcome, the instance id the hand touched, 0 for the table.
        settle_steps: simulation steps the scene took to come to rest after the attempt.
        frozen: how many objects were static during the motions (``AttemptConfig.freeze_margin``).
        motion_s, settle_s: wall-clock seconds of the attempt's motions (pre-grasp to lift and
            check) and of the settling after it.
    """

    outcome: str
    grasped_instance: int = 0
    removed: list[int] = dataclasses.field(default_factory=list)
    knocked_off: list[int] = dataclasses.field(default_factory=list)
    opening_after_close: float = float("nan")
    collided_with: int | None = None
    settle_steps: int = 0
    frozen: int = 0
    motion_s: float = 0.0
    settle_s: float = 0.0


#: Where the hand waits between attempts (grasp frame -> world): high above the table, pointing down.
PARK_POSE = make_transform(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 1.5])


class GraspWorld:
    """A settled scene in a live PyBullet world, with a hand that attempts grasps.

    ``objects`` are the scene's instances; their ``nocs_to_world`` are kept equal to the
    simulated poses after every attempt, so ``scene`` can be rendered at any time.
    """

    def __init__(self, objects: list[SceneObject], table: TableConfig, physics: PhysicsConfig,
                 geometry: GripperGeometry, dynamics: GripperDynamics, attempt: AttemptConfig,
                 cache_dir=None, inertials: dict | None = None):
        self.attempt_config = attempt
        self.world = PhysicsWorld(table, physics, cache_dir, inertials)
        self.objects = list(objects)
        self.bodies = {o.instance_id: self.world.add_body(o.asset, o.nocs_to_world) for o in self.objects}
        self.gripper = Gripper(self.world.client, geometry, dynamics, PARK_POSE)
        self._closed = False
        self.settle()  # contacts form again in the new world; nothing should move much
        self.knock_off_check()

    @property
    def client(self):
        return self.world.client

    @property
    def time_step(self) -> float:
        return self.world.config.time_step

    @property
    def scene(self) -> Scene:
        return Scene(0, self.objects)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.world.close()

    # -- state ------------------------------------------------------------------------------
    def _sync_poses(self) -> None:
        for o in self.objects:
            o.nocs_to_world = self.world.mesh_pose(self.bodies[o.instance_id], o.asset)

    def settle(self) -> int:
        """Step until every object is at rest or ``max_settle_steps``; returns the steps taken.

        At rest means no object moved, over the last ``settle_window`` steps, by more than the
        recipe's speed thresholds times that window's duration (``PhysicsWorld.moved_within``). This tests
        the poses, not ``getBaseVelocity``: in pile scenes PyBullet kept reporting up to 5 mm/s and
        0.12 rad/s for a resting object whose pose did not change at all in 10 s, so a velocity test
        ran every such settle to the step cap (``docs/grasping.md``).
        """
        steps, _, _ = self.world.step_until_at_rest(list(self.bodies.values()), self.attempt_config.max_settle_steps,
                                                    rest_test="pose", stop_on_fall=False)
        self._sync_poses()
        return steps

    def remove(self, instance_id: int) -> None:
        self.client.removeBody(self.bodies.pop(instance_id))
        self.objects = [o for o in self.objects if o.instance_id != instance_id]

    def knock_off_check(self) -> list[int]:
        """Remove and return the ids of objects that left the table (below its top or beyond its edge)."""
        self._sync_poses()
        gone = [o.instance_id for o in self.objects if self.world.off_table(o, o.nocs_to_world)]
        for iid in gone:
            self.remove(iid)
        return gone

    def _instance_of_body(self, body: int) -> int:
        """The instance id of an object's body; 0 for the table or any other body."""
        for iid, b in self.bodies.items():
            if b == body:
                return iid
        return 0

    def _centre_z(self, instance_id: int) -> float:
        """World z of the body's centre of mass, metres."""
        return float(self.client.getBasePositionAndOrientation(self.bodies[instance_id])[0][2])

    def _touches_table(self, instance_id: int) -> bool:
        return bool(self.client.getContactPoints(bodyA=self.bodies[instance_id], bodyB=self.world.table_body))

    # -- the attempt ------------------------------------------------------------------------
    def attempt(self, grasp_to_world: np.ndarray, opening: float, frames=None) -> AttemptResult:
        """Run one grasp attempt at ``grasp_to_world`` (4, 4) with the pads ``opening`` apart (m).

        ``frames``, when given, is called with no argument at the pre-grasp, the grasp, after
        closing and after the lift (to record pictures of the attempt).
        """
        cfg, g = self.attempt_config, self.gripper
        dt = self.time_step
        pregrasp = grasp_to_world @ make_transform(translation=[0.0, 0.0, -cfg.pregrasp_distance])
        t0 = time.perf_counter()
        g.teleport(pregrasp, opening)
        frozen = ([] if cfg.freeze_margin is None
                  else self.freeze_far_objects(self.swept_box(grasp_to_world), cfg.freeze_margin))
        try:
            result = self._attempt(grasp_to_world, pregrasp, dt, frames)
        finally:
            self.unfreeze(frozen)
        result.frozen = len(frozen)
        g.park()
        t1 = time.perf_counter()
        result.settle_steps = self.settle()
        result.motion_s, result.settle_s = t1 - t0, time.perf_counter() - t1
        result.knocked_off = self.knock_off_check()
        result.removed = ([result.grasped_instance] if result.grasped_instance else []) + result.knocked_off
        return result

    def swept_box(self, grasp_to_world: np.ndarray) -> np.ndarray:
        """(2, 3) world box (min, max corners, m) holding the hand over the whole attempt.

        Call with the hand at the pre-grasp pose and opening. The hand only translates: along its z
        to the grasp pose, then straight up by ``lift_height``, and the fingers only close, so the
        box of its links at the pre-grasp, moved to the two other positions, bounds every pose.
        """
        c, body = self.client, self.gripper.body
        lows, highs = zip(*(c.getAABB(body, link) for link in (-1, Gripper.LEFT, Gripper.RIGHT)))
        low, high = np.min(lows, axis=0), np.max(highs, axis=0)
        start = self.gripper.pose()[:3, 3]
        moves = [np.zeros(3), grasp_to_world[:3, 3] - start,
                 grasp_to_world[:3, 3] + [0.0, 0.0, self.attempt_config.lift_height] - start]
        return np.stack([low + np.min(moves, axis=0), high + np.max(moves, axis=0)])

    def freeze_far_objects(self, box: np.ndarray, margin: float) -> list[tuple[int, int]]:
        """Make static the objects the hand in ``box`` (2, 3) cannot move; returns (instance id, body).

        An object stays dynamic when its bounding box comes within ``margin`` (m) of ``box`` or
        when it touches (a contact point as the bodies lie now) such an object, which the hand may lift
        or push away from under it. The rest are at rest (the scene settled before the attempt; one
        still moving after a settle that reached ``max_settle_steps`` is held still for the attempt)
        and beyond the hand's reach; Bullet then skips their contacts with the table and with each
        other, which make most of a step's cost in clutter. Static objects still collide with the
        hand and with the moving objects, as the table does. ``unfreeze`` undoes it.
        """
        c = self.client
        c.performCollisionDetection()  # contacts as the bodies lie now
        low, high = box[0] - margin, box[1] + margin
        near = set()
        for iid, body in self.bodies.items():
            a, b = (np.asarray(v) for v in c.getAABB(body))
            if np.all(a <= high) and np.all(b >= low):
                near.add(body)
        reached = set(near)
        for body in near:
            reached.update(p[2] for p in c.getContactPoints(bodyA=body))
        frozen = [(iid, body) for iid, body in self.bodies.items() if body not in reached]
        for _, body in frozen:
            c.changeDynamics(body, -1, mass=0.0)
            c.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0])
        return frozen

    def unfreeze(self, frozen: list[tuple[int, int]]) -> None:
        """Give the bodies ``freeze_far_objects`` made static their mass and inertia back, at rest."""
        assets = {o.instance_id: o.asset for o in self.objects}
        for iid, body in frozen:
            self.world.restore_mass(body, assets[iid])

    def _attempt(self, grasp_to_world, pregrasp, dt, frames) -> AttemptResult:
        cfg, g = self.attempt_config, self.gripper
        if frames:
            self._sync_poses()
            frames()
        body = g.touching_now()
        if body is not None:
            return AttemptResult(OUTCOME_COLLISION_PREGRASP, collided_with=self._instance_of_body(body))
        if not g.move_linear(grasp_to_world, cfg.approach_speed, dt, abort_on_contact=True):
            return AttemptResult(OUTCOME_COLLISION_APPROACH, collided_with=self._instance_of_body(g.last_contact))
        if frames:
            self._sync_poses()
            frames()
        g.close(cfg.close_steps, cfg.close_stall_window, cfg.close_stall_tolerance)
        width = g.opening()
        if frames:
            self._sync_poses()
            frames()
        held = {self._instance_of_body(b) for b in g.bodies_between_fingers()} - {0}
        if not held:
            return AttemptResult(OUTCOME_EMPTY, opening_after_close=width)
        start_z = {iid: self._centre_z(iid) for iid in held}
        lifted = g.pose()
        lifted[:3, :3] = grasp_to_world[:3, :3]
        lifted[:3, 3] = grasp_to_world[:3, 3] + [0.0, 0.0, cfg.lift_height]
        g.move_linear(lifted, cfg.lift_speed, dt)
        g.close(cfg.hold_steps)  # keep squeezing while the object hangs
        self._sync_poses()
        if frames:
            frames()
        still = {self._instance_of_body(b) for b in g.bodies_between_fingers()} & held
        clear = [iid for iid in sorted(still) if not self._touches_table(iid)
                 and self._centre_z(iid) - start_z[iid] > cfg.min_lift_fraction * cfg.lift_height]
        if not clear:
            return AttemptResult(OUTCOME_SLIPPED, opening_after_close=width)
        grasped = clear[0]
        self.remove(grasped)
        return AttemptResult(OUTCOME_SUCCESS, grasped_instance=grasped, opening_after_close=width)
