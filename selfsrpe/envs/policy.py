"""Grasp policies on a wrapped observation (``EstimatorWrapper``): the estimate-driven best grasp
and the pose-free floor.

``BestGraspPolicy`` makes the grasp set of every valid slot from its estimate, ranks all grasps
by ``GraspActionAdapter.scores`` and returns the first one, best first, that passes every
feasibility check (at most ``max_cloud_checks`` cloud checks; the cloud check is the observed
depth cloud and, through ``GraspFeasibility.shape_collision_tolerance``, the other instances'
estimated shapes posed in the world). Fallbacks, flagged in
``GraspChoice.fallback``:

``avoid`` (world poses, e.g. this episode's failed grasps) skips near-duplicates of them, so a
stateless policy need not repeat a failed attempt on an unchanged scene. ``avoid_on_instance``
(instance id -> grasp -> object poses, ``GraspChoice.grasp_to_object``) does the same in the
object's own frame: a grasp that slipped off an object is not tried again on it after the
object moved. In the oracle's pile rounds (tuning seeds 201-230, not the benchmark's) a third of
the failed attempts repeated the previous failure on the same object this way.

- ``"ignore_cloud"``: no ranked grasp passed the cloud check: the best grasp that passes the
  checks without the cloud (from below, action space, table);
- ``"centroid_topdown"``: no grasp of any estimate passes even those: ``centroid_topdown_action``
  on the slot with the most visible pixels;
- ``"no_instance"``: nothing observed: a top-down grasp 10 cm above the world origin.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np
from gymnasium import spaces

from selfsrpe.envs.action_adapter import (VERTICAL_RING, VERTICAL_RING_ANGLE, GraspActionAdapter, GraspFeasibility,
                                          WorldActionCodec, estimate_clouds, scene_cloud)
from selfsrpe.envs.grasp_sets import GraspSetConfig
from selfsrpe.envs.observation_bridge import valid_slots
from selfsrpe.geometry.transforms import rotation_angle
from simgen.envs.gripper_geometry import FRANKA_LIKE, GripperGeometry
from simgen.transforms import apply, make_transform


@dataclasses.dataclass
class GraspChoice:
    """What a policy chose.

    Attributes:
        action: (7,) float32 env action.
        slot: the observation slot grasped (-1: none).
        instance_id: its instance id (0: none).
        grasp_index: index into the slot's grasp set (-1: not from a grasp set).
        score: the ranking score (0 for the centroid and no-instance fallbacks).
        feasible: whether it passed every feasibility check.
        fallback: None, "ignore_cloud", "centroid_topdown" or "no_instance" (module docstring).
        grasp_to_world: (4, 4) the chosen grasp pose in the world (before the action's clipping).
        width: its opening, metres.
        grasp_to_object: (4, 4) the chosen grasp in the estimate's object frame (None when it is
            not from a grasp set).
    """

    action: np.ndarray
    slot: int
    instance_id: int
    grasp_index: int
    score: float
    feasible: bool
    fallback: str | None = None
    grasp_to_world: np.ndarray | None = None
    width: float = 0.0
    grasp_to_object: np.ndarray | None = None


def topdown_rotation(closing_axis_xy: np.ndarray) -> np.ndarray:
    """(3, 3) grasp -> world rotation of a top-down grasp: z = -world z, y = the horizontal
    closing axis (2,) (normalised here), x = y × z."""
    y = np.array([closing_axis_xy[0], closing_axis_xy[1], 0.0], dtype=np.float64)
    y /= np.linalg.norm(y)
    z = np.array([0.0, 0.0, -1.0])
    return np.stack([np.cross(y, z), y, z], axis=1)


def centroid_topdown_pose(obs: dict, slot: int | None = None, gripper: GripperGeometry = FRANKA_LIKE,
                          below_top: float = 0.02) -> tuple[np.ndarray, float]:
    """The (grasp -> world (4, 4), width m) of ``centroid_topdown_action``."""
    slots = valid_slots(obs)
    if len(slots) == 0:
        raise ValueError("centroid_topdown_action: the observation has no valid slot")
    if slot is None:
        slot = int(slots[np.argmax(np.asarray(obs["visible_pixels"])[slots])])
    points = np.asarray(obs["points"][slot], np.float64)
    points = points[np.any(points != 0, axis=1)]  # zero rows pad a slot
    if len(points) == 0:
        raise ValueError(f"centroid_topdown_action: slot {slot} has no points")
    world = apply(np.asarray(obs["camera_to_world"], np.float64), points)
    centroid = world.mean(axis=0)
    spread = world[:, :2] - centroid[:2]
    _, vectors = np.linalg.eigh(spread.T @ spread)  # ascending eigenvalues: column 0 the narrow axis
    rotation = topdown_rotation(vectors[:, 0])
    tcp_z = max(world[:, 2].max() - below_top, gripper.tip_beyond_tcp + 0.002)
    return make_transform(rotation, [centroid[0], centroid[1], tcp_z]), gripper.max_opening


def centroid_topdown_action(obs: dict, slot: int | None = None, gripper: GripperGeometry = FRANKA_LIKE,
                            below_top: float = 0.02, action_space: spaces.Box | None = None,
                            codec=None) -> np.ndarray:
    """(7,) float32 pose-free action: a top-down grasp at the world centroid of one instance's cloud.

    ``slot`` defaults to the valid slot with the most visible pixels. The fingers close across the
    cloud's narrow horizontal direction (perpendicular to the principal axis of its world x-y
    spread); the TCP sits ``below_top`` under the cloud's highest point, but keeps the fingertips
    2 mm above the table; the opening is ``gripper.max_opening``. Clipped into ``action_space``
    when given. ``codec`` (``encode(grasp_to_world, width)``; the env's ``action_codec``) makes
    the action; ``WorldActionCodec`` (the plain world layout) by default.
    """
    pose, width = centroid_topdown_pose(obs, slot, gripper, below_top)
    action = np.asarray((WorldActionCodec() if codec is None else codec).encode(pose, width), dtype=np.float32)
    if action_space is not None:
        action = np.clip(action, action_space.low, action_space.high).astype(np.float32)
    return action


class BestGraspPolicy:
    """The best-ranked feasible grasp over all instances of a wrapped observation."""

    def __init__(self, action_space: spaces.Box, gripper: GripperGeometry = FRANKA_LIKE,
                 grasp_config: GraspSetConfig = GraspSetConfig(), feasibility: GraspFeasibility = GraspFeasibility(),
                 max_cloud_checks: int = 200, codec=None, avoid_distance: float = 0.01,
                 avoid_angle: float = np.deg2rad(15.0), vertical_approach: bool = True,
                 vertical_ring: int = VERTICAL_RING, vertical_ring_angle: float = VERTICAL_RING_ANGLE):
        self.adapter = GraspActionAdapter(action_space, gripper, grasp_config, feasibility, codec,
                                          vertical_approach=vertical_approach, vertical_ring=vertical_ring,
                                          vertical_ring_angle=vertical_ring_angle)
        self.max_cloud_checks = int(max_cloud_checks)
        self.avoid_distance, self.avoid_angle = float(avoid_distance), float(avoid_angle)

    def _avoided(self, pose: np.ndarray, avoid: Sequence[np.ndarray]) -> bool:
        for other in avoid:
            if np.linalg.norm(pose[:3, 3] - other[:3, 3]) <= self.avoid_distance and \
                    rotation_angle(pose[:3, :3].T @ other[:3, :3]) <= self.avoid_angle:
                return True
        return False

    @classmethod
    def from_env(cls, env, planner=None, **kwargs) -> "BestGraspPolicy":
        """A policy with ``env``'s action space and ``env.unwrapped.gripper``; ``planner``, a
        ``selfsrpe.envs.planner_config.PlannerConfig``, gives its settings (keyword arguments
        override them)."""
        if planner is not None:
            kwargs = {"grasp_config": planner.grasp_set, "feasibility": planner.feasibility,
                      "vertical_approach": planner.vertical_approach, "vertical_ring": planner.vertical_ring,
                      "vertical_ring_angle": planner.vertical_ring_angle, "max_cloud_checks": planner.max_cloud_checks,
                      **kwargs}
        return cls(env.action_space, getattr(env.unwrapped, "gripper", FRANKA_LIKE),
                   codec=getattr(env.unwrapped, "action_codec", None), **kwargs)

    def __call__(self, obs: dict, avoid: Sequence[np.ndarray] = (),
                 avoid_on_instance: Mapping[int, Sequence[np.ndarray]] | None = None) -> GraspChoice:
        """The choice for a wrapped observation ``obs``. ``avoid``: world grasp poses (4, 4) not to
        try again (say, the ones that failed in this episode; the policy keeps no state): a
        candidate within ``avoid_distance`` of one's TCP and ``avoid_angle`` of its rotation is
        skipped, in the ``ignore_cloud`` fallback too (not in the centroid and no-instance ones).
        ``avoid_on_instance``: instance id -> grasp -> object poses (4, 4) not to try again on that
        instance, compared in the object frame of its current estimate with the same tolerances."""
        adapter = self.adapter
        slots = valid_slots(obs)
        if len(slots) == 0:
            pose = make_transform(topdown_rotation(np.array([0.0, 1.0])), [0.0, 0.0, 0.1])
            width = adapter.gripper.max_opening
            return GraspChoice(adapter.encode(pose, width), -1, 0, -1, 0.0, False, "no_instance", pose, width)
        candidates = []  # (score, slot, grasp index, pose, width)
        ids = np.asarray(obs["instance_ids"])
        object_poses = {}
        uses_unseen, max_unseen = adapter.feasibility.uses_unseen_space, adapter.feasibility.max_unseen_fraction
        for slot in slots:
            grasps = adapter.grasp_set(obs, int(slot))
            if len(grasps) == 0:
                continue
            object_poses[int(slot)] = grasps.poses
            poses = adapter.world_poses(obs, int(slot), grasps)
            unseen = adapter.unseen_fractions(obs, poses, grasps.widths) if uses_unseen else None
            flips = adapter.flip_failures(obs, int(slot), grasps) if adapter.feasibility.flip_weight > 0 else None
            scores = adapter.scores(poses, grasps, float(obs["estimate"]["score"][slot]), unseen, flips)
            failed_here = (avoid_on_instance or {}).get(int(ids[slot]), ())
            for g in range(len(grasps)):
                if self._avoided(poses[g], avoid) or self._avoided(grasps.poses[g], failed_here):
                    continue
                if max_unseen is not None and unseen[g] > max_unseen:
                    continue
                if adapter.cheap_reject(poses[g], float(grasps.widths[g])) is None:
                    candidates.append((float(scores[g]), int(slot), g, poses[g], float(grasps.widths[g])))
        if not candidates:
            slot = int(slots[np.argmax(np.asarray(obs["visible_pixels"])[slots])])
            pose, width = centroid_topdown_pose(obs, slot, adapter.gripper)
            return GraspChoice(adapter.encode(pose, width), slot, int(ids[slot]), -1, 0.0, False, "centroid_topdown",
                               pose, width)
        candidates.sort(key=lambda c: (-c[0], c[1], c[2]))  # ties: lower slot, then lower index
        cloud = scene_cloud(obs, adapter.feasibility.max_scene_points)
        shapes, others = estimate_clouds(obs), {}
        shape_tolerance = adapter.feasibility.shape_collision_tolerance
        for score, slot, g, pose, width in candidates[:self.max_cloud_checks]:
            if adapter.collision_count(pose, width, cloud) > adapter.feasibility.collision_tolerance:
                continue
            if shape_tolerance is not None:
                if slot not in others:
                    rest = [p for s, p in shapes.items() if s != slot]
                    others[slot] = np.concatenate(rest) if rest else np.zeros((0, 3))
                if len(others[slot]) and adapter.collision_count(pose, width, others[slot]) > shape_tolerance:
                    continue
            return GraspChoice(adapter.encode(pose, width), slot, int(ids[slot]), g, score, True, None, pose, width,
                               object_poses[slot][g])
        score, slot, g, pose, width = candidates[0]
        return GraspChoice(adapter.encode(pose, width), slot, int(ids[slot]), g, score, False, "ignore_cloud", pose,
                           width, object_poses[slot][g])
