"""From a discrete grasp choice (instance slot, grasp index) to the grasping env's world action.

Actions: a world grasp (grasp -> world pose, opening width) becomes the env's (7,) float32 action
through a codec with ``encode(grasp_to_world, width)`` and ``decode(action)``: the env's own
``env.unwrapped.action_codec`` (``simgen.envs.grasp_env.GraspActionCodec``, normalised to
[-1, 1]^7) when it has one, else ``WorldActionCodec``, the plain world layout ``[x, y, z, rx, ry,
rz, width]`` (TCP in the world, m; rotation vector of grasp -> world, rad; opening, m).
The world grasp is ``camera_to_world @ [R | t] @ grasp_in_object`` with ``R, t`` the rigid part
of the slot's estimate (``p_cam = R @ p_obj + t``, ``p_obj = scale * p_nocs``) and
``grasp_in_object`` from ``selfsrpe.envs.grasp_sets`` (grasp frame: TCP origin, z approach,
y closing, x = y × z), made from ``grasp_shape``: the estimated shape, joined, when
``GraspSetConfig.observed_points`` is set, by the slot's observed points within
``observed_max_gap`` of it.

Feasibility against what the camera saw (``GraspFeasibility``), in this order:

1. ``from_below`` (too steep from the side or below): the approach z has a world z component
   above ``max_approach_up`` (-0.7: the approach must point down, within about 45° of vertical).
   In the simulated clutter-removal runs, tilted approaches (the object frame's cube diagonals,
   55° from vertical on an upright object) slipped or hit the target far more often than
   near-vertical ones: oracle grasp success on 4 packed + 4 pile rounds went from 65 % / 25 %
   (limit 0.3) to the figures in the README with this limit.
2. ``outside_action_space``: the action is outside the env's action Box.
3. ``below_table``: a corner of a gripper box, at any checked pose, lies below
   ``table_clearance`` (2 mm) in world z.
4. ``collision``: more than ``collision_tolerance`` points of the observed scene cloud (the whole
   depth image back-projected to the world, subsampled) lie inside the gripper boxes, grown by
   ``collision_margin``, at one of ``approach_checks`` poses from the pre-grasp
   (``pregrasp_distance`` back along grasp z, as the env's attempt) to the final pose.

``BestGraspPolicy`` adds a fifth check: at most ``shape_collision_tolerance`` points of the other
instances' estimated shapes, posed in the world (``estimate_clouds``), inside the grown boxes over
the same approach poses (the depth image shows only their near side).

Ranking: ``quality_weight * grasp quality + estimate_weight * estimate score + topdown_weight *
max(0, -approach_z_world) - unseen_weight * unseen fraction`` (a top-down approach has
approach_z_world = -1; the unseen fraction, ``selfsrpe.envs.unseen_space``, is the share of the
gripper's sweep through space the camera did not see) - flip_weight * the share of the
estimate's tied half turns on which the grasp would not hold (``selfsrpe.envs.flip_robustness``).
``BestGraspPolicy`` drops grasps whose unseen fraction exceeds ``max_unseen_fraction``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from gymnasium import spaces
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from selfsrpe.envs.flip_robustness import flip_failures
from selfsrpe.envs.grasp_sets import GraspSet, GraspSetConfig, even_rows, gripper_bounds, make_grasp_set
from selfsrpe.envs.unseen_space import unseen_fractions
from simgen import CATEGORIES
from simgen.config import ConfigError
from simgen.camera import backproject
from simgen.envs.gripper_geometry import FRANKA_LIKE, GripperGeometry
from simgen.transforms import apply, invert, make_transform


@dataclasses.dataclass(frozen=True)
class GraspFeasibility:
    """Settings of the feasibility checks and of the ranking (lengths in metres)."""

    pregrasp_distance: float = 0.05
    approach_checks: int = 6
    collision_margin: float = 0.003
    collision_tolerance: int = 3
    max_scene_points: int = 20000
    table_clearance: float = 0.002
    max_approach_up: float = -0.7
    quality_weight: float = 0.5
    estimate_weight: float = 0.25
    #: 1.0 was tried on 2026-12-17: oracle pile success on tuning seeds 201-230 went 69.6 % ->
    #: 72.9 %, but on the benchmark's seed 0 the oracle's pile success fell (72.0 % -> 66.7 %):
    #: noise at this sample size either way, so it stays 0.25 (docs/grasping.md).
    topdown_weight: float = 0.25
    #: The other instances' estimated shapes, posed in the world (``estimate_clouds``), are a
    #: second collision cloud: the camera sees only their near side, and the hand's 20 cm palm
    #: hit their hidden parts. At most this many of their points may lie inside the (grown)
    #: boxes; None skips the check.
    shape_collision_tolerance: int | None = 0
    #: Space the camera did not see (``selfsrpe.envs.unseen_space``): the fraction of the
    #: gripper's sweep behind an observed surface or outside the image. ``unseen_weight`` times
    #: it is taken off the ranking score; grasps above ``max_unseen_fraction`` are dropped (None:
    #: none are); a point counts as unseen ``unseen_depth_margin`` behind the observed depth.
    unseen_weight: float = 0.0
    max_unseen_fraction: float | None = None
    unseen_depth_margin: float = 0.01
    #: Half-turn ties (``selfsrpe.envs.flip_robustness``): ``flip_weight`` times the share of the
    #: estimate's half turns that fit the observed points within ``flip_tie_tolerance`` of it and on
    #: which a grasp would not hold is taken off that grasp's ranking score (0, the default: off).
    flip_weight: float = 0.0
    flip_tie_tolerance: float = 0.1

    def __post_init__(self) -> None:
        if self.flip_weight < 0:
            raise ConfigError(f"flip_weight: must be >= 0, got {self.flip_weight}")
        if not self.flip_tie_tolerance >= 0:
            raise ConfigError(f"flip_tie_tolerance: must be >= 0, got {self.flip_tie_tolerance}")
        if self.unseen_weight < 0:
            raise ConfigError(f"unseen_weight: must be >= 0, got {self.unseen_weight}")
        if self.max_unseen_fraction is not None and not 0.0 <= self.max_unseen_fraction <= 1.0:
            raise ConfigError(f"max_unseen_fraction: must lie in [0, 1] (or null), "
                             f"got {self.max_unseen_fraction}")
        if not self.unseen_depth_margin >= 0:
            raise ConfigError(f"unseen_depth_margin: must be >= 0, got {self.unseen_depth_margin}")

    @property
    def uses_unseen_space(self) -> bool:
        return self.unseen_weight > 0 or self.max_unseen_fraction is not None


def scene_cloud(obs: dict, max_points: int = 20000) -> np.ndarray:
    """(P, 3) float64 world points of the observation's depth image: every pixel with depth > 0,
    in raster order, subsampled with an even stride to at most ``max_points`` (no randomness)."""
    depth = np.asarray(obs["depth"], dtype=np.float32)
    rows, cols = np.nonzero(depth > 0)
    pick = even_rows(len(rows), max_points)
    rows, cols = rows[pick], cols[pick]
    camera_points = backproject(depth, np.asarray(obs["intrinsics"], np.float64), rows, cols).astype(np.float64)
    return apply(np.asarray(obs["camera_to_world"], np.float64), camera_points)


def estimate_clouds(obs: dict) -> dict[int, np.ndarray]:
    """{slot: (M, 3) float64 world points of its estimated shape} for every valid slot: the NOCS
    shape ``obs["estimate"]["shape"]`` times the estimated scale, through ``object_to_world``."""
    estimate = obs["estimate"]
    clouds = {}
    for slot in np.flatnonzero(np.asarray(obs["valid"])):
        shape = np.asarray(estimate["shape"][slot], np.float64).reshape(-1, 3) * float(estimate["scale"][slot])
        clouds[int(slot)] = apply(object_to_world(obs, int(slot)), shape)
    return clouds


def object_to_world(obs: dict, slot: int) -> np.ndarray:
    """(4, 4) rigid object -> world transform of slot ``slot``'s estimate (object frame: NOCS axes,
    metres): ``camera_to_world @ [R | t]``."""
    estimate = obs["estimate"]
    object_to_camera = make_transform(np.asarray(estimate["rotation"][slot], np.float64),
                                      np.asarray(estimate["translation"][slot], np.float64))
    return np.asarray(obs["camera_to_world"], np.float64) @ object_to_camera


def observed_in_nocs(obs: dict, slot: int, max_points: int) -> np.ndarray:
    """(M, 3) float64: at most ``max_points`` of slot ``slot``'s observed cloud (camera frame; the
    zero rows that pad it dropped), at an even stride, in the NOCS frame of its estimate:
    ``(R^T (p - t)) / scale``."""
    points = np.asarray(obs["points"][slot], np.float64).reshape(-1, 3)
    points = points[np.any(points != 0, axis=1)]
    estimate = obs["estimate"]
    scale = float(estimate["scale"][slot])
    if len(points) == 0 or max_points <= 0 or not scale > 0:
        return np.zeros((0, 3))
    points = points[even_rows(len(points), max_points)]
    rotation = np.asarray(estimate["rotation"][slot], np.float64)
    translation = np.asarray(estimate["translation"][slot], np.float64)
    return (points - translation) @ rotation / scale


def pose_to_action(grasp_to_world: np.ndarray, width: float) -> np.ndarray:
    """(7,) float32 ``[x, y, z, rotvec, width]`` of a (4, 4) grasp -> world pose."""
    rotvec = Rotation.from_matrix(grasp_to_world[:3, :3]).as_rotvec()
    return np.concatenate([grasp_to_world[:3, 3], rotvec, [width]]).astype(np.float32)


def action_to_pose(action: np.ndarray) -> tuple[np.ndarray, float]:
    """The (4, 4) grasp -> world pose and the width of a (7,) action (inverse of ``pose_to_action``)."""
    action = np.asarray(action, dtype=np.float64)
    return make_transform(Rotation.from_rotvec(action[3:6]).as_matrix(), action[:3]), float(action[6])


#: The default ring of world approach directions around straight down: how many, and their angle
#: from vertical (degrees). ``BestGraspPolicy`` and ``PlannerConfig`` take their defaults from here.
VERTICAL_RING, VERTICAL_RING_ANGLE = 6, 25.0


def world_approach_directions(ring: int, angle_deg: float) -> np.ndarray:
    """(1 + ring, 3) unit world approach directions: straight down (0, 0, -1), then ``ring``
    directions ``angle_deg`` degrees from it, evenly spaced in azimuth from world +x."""
    if ring < 0 or not 0.0 <= angle_deg < 90.0:
        raise ValueError(f"world_approach_directions: need ring >= 0 and 0 <= angle < 90 degrees, got {ring}, "
                         f"{angle_deg}")
    tilt = np.deg2rad(angle_deg)
    azimuths = 2 * np.pi * np.arange(ring) / max(ring, 1)
    ring_dirs = np.stack([np.sin(tilt) * np.cos(azimuths), np.sin(tilt) * np.sin(azimuths),
                          np.full(ring, -np.cos(tilt))], axis=1)
    return np.concatenate([[[0.0, 0.0, -1.0]], ring_dirs.reshape(-1, 3)])


class WorldActionCodec:
    """The plain world action layout ``[x, y, z, rx, ry, rz, width]`` (``pose_to_action``)."""

    @staticmethod
    def encode(grasp_to_world: np.ndarray, width: float) -> np.ndarray:
        return pose_to_action(grasp_to_world, width)

    @staticmethod
    def decode(action: np.ndarray) -> tuple[np.ndarray, float]:
        return action_to_pose(action)


class GraspActionAdapter:
    """Turns (slot, grasp index) into an env action and checks grasps against the observed scene.

    Args:
        action_space: the env's action Box (7,).
        gripper: the env's gripper geometry.
        grasp_config: how grasp sets are generated from the estimates.
        feasibility: the checks and the ranking weights (module docstring).
        codec: world grasp <-> action (``encode``/``decode``); ``WorldActionCodec`` by default.
        vertical_approach: also generate grasps approaching straight down in the world and
            along ``vertical_ring`` directions ``vertical_ring_angle`` degrees from it
            (``world_approach_directions``; the estimate's pose turns them into the object
            frame, ``make_grasp_set``'s ``extra_directions``). An object lying tilted has few of
            the object frame's 14 fixed directions within the 45 degrees of vertical that
            ``max_approach_up`` allows.
    """

    def __init__(self, action_space: spaces.Box, gripper: GripperGeometry = FRANKA_LIKE,
                 grasp_config: GraspSetConfig = GraspSetConfig(), feasibility: GraspFeasibility = GraspFeasibility(),
                 codec=None, vertical_approach: bool = True, vertical_ring: int = VERTICAL_RING,
                 vertical_ring_angle: float = VERTICAL_RING_ANGLE):
        self.action_space = action_space
        self.vertical_approach = bool(vertical_approach)
        self.world_directions = world_approach_directions(vertical_ring, vertical_ring_angle)
        self.gripper = gripper
        self.grasp_config = grasp_config
        self.feasibility = feasibility
        self.codec = WorldActionCodec() if codec is None else codec

    @classmethod
    def from_env(cls, env, **kwargs) -> "GraspActionAdapter":
        """An adapter with ``env``'s action space, ``env.unwrapped.gripper`` and
        ``env.unwrapped.action_codec`` (each where the env has it)."""
        return cls(env.action_space, getattr(env.unwrapped, "gripper", FRANKA_LIKE),
                   codec=getattr(env.unwrapped, "action_codec", None), **kwargs)

    def encode(self, grasp_to_world: np.ndarray, width: float) -> np.ndarray:
        """The env action of a world grasp, clipped into the action space (float32 rounding)."""
        return self.clip(np.asarray(self.codec.encode(grasp_to_world, float(width)), dtype=np.float32))

    def decode(self, action: np.ndarray) -> tuple[np.ndarray, float]:
        """(grasp -> world (4, 4), opening width m) of an env action."""
        return self.codec.decode(action)

    # -- grasps of an observation ----------------------------------------------------------------

    def grasp_set(self, obs: dict, slot: int) -> GraspSet:
        """The grasp set (object frame) of slot ``slot``'s estimate in ``obs["estimate"]``: only approaches that
        pass the from-below check (``max_approach_up``) are generated."""
        if not int(np.asarray(obs["valid"])[slot]):
            return GraspSet.empty()
        estimate = obs["estimate"]
        category = CATEGORIES[int(np.asarray(obs["categories"])[slot])]
        rotation = object_to_world(obs, slot)[:3, :3]
        extra = None
        if self.vertical_approach:  # rows d -> R^T d: the world directions in the object frame
            extra = self.world_directions @ rotation
        return make_grasp_set(self.grasp_shape(obs, slot), float(estimate["scale"][slot]), category, self.gripper,
                              self.grasp_config, extra_directions=extra, up=rotation[2],  # world z, object frame
                              max_approach_up=self.feasibility.max_approach_up)

    def grasp_shape(self, obs: dict, slot: int) -> np.ndarray:
        """(N, 3) float64 NOCS points the grasp set of slot ``slot`` is made from: its estimated
        shape, joined (``GraspSetConfig.observed_points``) by up to that many of its observed
        points that lie within ``observed_max_gap`` of the estimated shape (``observed_in_nocs``)."""
        estimate = obs["estimate"]
        shape = np.asarray(estimate["shape"][slot], np.float64).reshape(-1, 3)
        config = self.grasp_config
        if config.observed_points == 0 or len(shape) == 0:
            return shape
        observed = observed_in_nocs(obs, slot, config.observed_points)
        if len(observed) == 0:
            return shape
        scale = float(estimate["scale"][slot])
        gap = cKDTree(shape * scale).query(observed * scale)[0]
        return np.concatenate([shape, observed[gap <= config.observed_max_gap]])

    def world_poses(self, obs: dict, slot: int, grasps: GraspSet) -> np.ndarray:
        """(G, 4, 4) grasp -> world poses of ``grasps`` of slot ``slot``."""
        return np.einsum("ij,gjk->gik", object_to_world(obs, slot), grasps.poses)

    def action(self, obs: dict, slot: int, grasp_index: int, grasps: GraspSet | None = None) -> np.ndarray:
        """(7,) float32 env action of grasp ``grasp_index`` of slot ``slot`` (its grasp set is made
        from ``obs`` unless given)."""
        grasps = self.grasp_set(obs, slot) if grasps is None else grasps
        if not 0 <= grasp_index < len(grasps):
            raise IndexError(f"grasp index {grasp_index}: slot {slot} has {len(grasps)} grasps")
        pose = self.world_poses(obs, slot, grasps)[grasp_index]
        return self.encode(pose, float(grasps.widths[grasp_index]))

    def clip(self, action: np.ndarray) -> np.ndarray:
        """``action`` clipped into the action space (float32 rounding at its bounds)."""
        low, high = self.action_space.low, self.action_space.high
        return np.clip(action, low, high).astype(self.action_space.dtype)

    def scores(self, world_poses: np.ndarray, grasps: GraspSet, estimate_score: float,
               unseen: np.ndarray | None = None, flips: np.ndarray | None = None) -> np.ndarray:
        """(G,) ranking scores (module docstring); ``unseen``: (G,) unseen fractions
        (``unseen_fractions``), None for none; ``flips``: (G,) half-turn failure shares
        (``flip_failures``), None for none."""
        f = self.feasibility
        topdown = np.maximum(0.0, -world_poses[:, 2, 2])
        score = (f.quality_weight * grasps.quality + f.estimate_weight * float(estimate_score)
                 + f.topdown_weight * topdown)
        if unseen is not None:
            score = score - f.unseen_weight * np.asarray(unseen, np.float64)
        return score if flips is None else score - f.flip_weight * np.asarray(flips, np.float64)

    def flip_failures(self, obs: dict, slot: int, grasps: GraspSet) -> np.ndarray:
        """(G,) share of the slot's tied half turns on which each grasp would not hold
        (``selfsrpe.envs.flip_robustness.flip_failures``, on ``shape_points`` of its grasp shape and
        as many of its observed points)."""
        estimate = obs["estimate"]
        scale = float(estimate["scale"][slot])
        shape = self.grasp_shape(obs, slot)
        shape = shape[even_rows(len(shape), self.grasp_config.shape_points)] * scale
        observed = observed_in_nocs(obs, slot, self.grasp_config.shape_points) * scale
        category = CATEGORIES[int(np.asarray(obs["categories"])[slot])]
        return flip_failures(shape, observed, category, grasps, self.gripper, self.feasibility.flip_tie_tolerance,
                             self.grasp_config.min_points)

    def unseen_fractions(self, obs: dict, world_poses: np.ndarray, widths: np.ndarray) -> np.ndarray:
        """(G,) share of each world grasp's sweep (G, 4, 4) through space the observation's depth
        image did not see (``selfsrpe.envs.unseen_space.unseen_fractions``)."""
        f = self.feasibility
        return unseen_fractions(world_poses, widths, obs["depth"], obs["intrinsics"], obs["camera_to_world"],
                                self.gripper, f.pregrasp_distance, f.approach_checks, f.unseen_depth_margin)

    # -- feasibility -----------------------------------------------------------------------------

    def approach_poses(self, grasp_to_world: np.ndarray) -> np.ndarray:
        """(A, 4, 4) poses from the pre-grasp to the final pose along the grasp's z."""
        f = self.feasibility
        backs = np.linspace(f.pregrasp_distance, 0.0, max(f.approach_checks, 2))
        poses = np.repeat(grasp_to_world[None], len(backs), axis=0)
        poses[:, :3, 3] -= backs[:, None] * grasp_to_world[None, :3, 2]
        return poses

    def cheap_reject(self, grasp_to_world: np.ndarray, width: float) -> str | None:
        """The reason a grasp fails a check that needs no cloud (``from_below``,
        ``outside_action_space``, ``below_table``), or None."""
        f = self.feasibility
        if grasp_to_world[2, 2] > f.max_approach_up:
            return "from_below"
        action = self.codec.encode(grasp_to_world, width)
        tol = 1e-5
        if np.any(action < self.action_space.low - tol) or np.any(action > self.action_space.high + tol):
            return "outside_action_space"
        corners = []
        for centre, half in self.gripper.boxes(width):
            signs = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], float)
            corners.append(centre + signs * half)
        corners = np.concatenate(corners)
        for pose in self.approach_poses(grasp_to_world):
            if np.min(apply(pose, corners)[:, 2]) < f.table_clearance:
                return "below_table"
        return None

    def collision_count(self, grasp_to_world: np.ndarray, width: float, cloud: np.ndarray) -> int:
        """The largest number of ``cloud`` points (P, 3), world, inside the gripper boxes (grown by
        ``collision_margin``) over the approach poses."""
        f = self.feasibility
        q0 = apply(invert(grasp_to_world), cloud)  # grasp frame of the final pose
        corners_low, corners_high = gripper_bounds(self.gripper, width, f.collision_margin)
        # Backing off by d along z moves the points to q0 + d e_z: keep those any pose can reach.
        near = np.all((q0[:, :2] >= corners_low[:2]) & (q0[:, :2] <= corners_high[:2]), axis=1)
        near &= (q0[:, 2] >= corners_low[2] - f.pregrasp_distance) & (q0[:, 2] <= corners_high[2])
        q0 = q0[near]
        worst = 0
        for back in np.linspace(f.pregrasp_distance, 0.0, max(f.approach_checks, 2)):
            q = q0 + np.array([0.0, 0.0, back])
            worst = max(worst, int(self.gripper.points_inside(q, width, margin=f.collision_margin).sum()))
        return worst

    def reject_reason(self, grasp_to_world: np.ndarray, width: float, cloud: np.ndarray | None) -> str | None:
        """Why a world grasp is infeasible (module docstring), or None; ``cloud`` None skips the
        collision check."""
        reason = self.cheap_reject(grasp_to_world, width)
        if reason is None and cloud is not None and \
                self.collision_count(grasp_to_world, width, cloud) > self.feasibility.collision_tolerance:
            reason = "collision"
        return reason

    def feasible(self, obs: dict, slot: int, grasps: GraspSet | None = None) -> np.ndarray:
        """(G,) bool: which grasps of slot ``slot`` pass every check against ``obs``."""
        grasps = self.grasp_set(obs, slot) if grasps is None else grasps
        cloud = scene_cloud(obs, self.feasibility.max_scene_points)
        poses = self.world_poses(obs, slot, grasps)
        return np.array([self.reject_reason(p, w, cloud) is None for p, w in zip(poses, grasps.widths)], dtype=bool)
