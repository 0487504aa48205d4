"""How much of a grasp's sweep passes through space the depth camera did not see.

A single depth view shows the near side of every object. Behind each observed surface lies space
that may be empty or may hold what the camera missed: the back of the target, a mug's handle, a
neighbour's hidden side. An estimator's shape is a guess there, and a finger that comes down
through it meets whatever the guess got wrong. A volumetric grasp planner (VGN's TSDF) sees this
space as unknown; here it is counted directly against the depth image.

For a grasp, sample points of the two fingers' boxes (``GripperGeometry``, grasp frame) at each
approach pose from the pre-grasp to the final pose (the env's attempt), move them into the camera
(OpenCV: z forward) and project them. (The palm stays above the target; the other instances'
hidden sides are ``BestGraspPolicy``'s shape check.) A point is

- *seen free* when its pixel's observed depth lies beyond it (the camera looked past it);
- *unseen* when its pixel's depth is nearer than the point by more than ``depth_margin`` (it
  lies behind an observed surface), or it projects outside the image or behind the camera;
- not counted when its pixel has no return (depth 0: the sensor's dropouts, most of them at
  depth edges, carry no information either way).

A grasp's unseen fraction is the largest, over the approach poses, of unseen / counted at that
pose (0 when nothing is counted): the fingers are deepest, and most hidden, at the final pose, and
averaging over the whole sweep would thin that out. Lengths in metres.
"""

from __future__ import annotations

import numpy as np

from simgen.envs.gripper_geometry import FRANKA_LIKE, GripperGeometry
from simgen.transforms import invert


def _grid(low: np.ndarray, high: np.ndarray, counts: tuple[int, int, int]) -> np.ndarray:
    axes = [np.linspace(lo, hi, n) if n > 1 else np.array([(lo + hi) / 2]) for lo, hi, n in zip(low, high, counts)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def gripper_samples(gripper: GripperGeometry = FRANKA_LIKE) -> tuple[np.ndarray, np.ndarray]:
    """Sample points of the two fingers in the grasp frame, independent of the opening.

    Returns:
        points: (P, 3) float64: a 3 x 2 x 6 grid over the +y finger's box, centred on y = 0, then
            the same for the -y finger.
        side: (P,) float64, +1 / -1: a point's y moves by side * (width / 2 + finger_thickness / 2)
            at opening ``width``.
    """
    half = gripper.finger_half_extents
    centre = gripper.finger_center(0.0, 1)
    finger = _grid(np.array([-half[0], -half[1], centre[2] - half[2]]),
                   np.array([half[0], half[1], centre[2] + half[2]]), (3, 2, 6))
    return np.concatenate([finger, finger]), np.concatenate([np.ones(len(finger)), -np.ones(len(finger))])


def unseen_fractions(grasp_to_world: np.ndarray, widths: np.ndarray, depth: np.ndarray, intrinsics: np.ndarray,
                     camera_to_world: np.ndarray, gripper: GripperGeometry = FRANKA_LIKE,
                     pregrasp_distance: float = 0.05, approach_checks: int = 6,
                     depth_margin: float = 0.01) -> np.ndarray:
    """(N,) unseen fraction of each grasp's sweep (module docstring).

    Args:
        grasp_to_world: (N, 4, 4) grasp poses in the world (grasp frame: z approach, y closing).
        widths: (N,) openings, metres.
        depth: (H, W) z-depth image, metres, 0 = no return.
        intrinsics: (3, 3) pinhole matrix of ``depth``.
        camera_to_world: (4, 4) OpenCV camera -> world.
        pregrasp_distance, approach_checks: the sweep: ``approach_checks`` poses from
            ``pregrasp_distance`` back along the grasp's z to the final pose.
        depth_margin: how far behind the observed surface a point must lie to be unseen.
    """
    poses = np.asarray(grasp_to_world, np.float64).reshape(-1, 4, 4)
    widths = np.asarray(widths, np.float64).reshape(-1)
    if len(widths) != len(poses):
        raise ValueError(f"unseen_fractions: {len(poses)} poses but {len(widths)} widths")
    if len(poses) == 0:
        return np.zeros(0)
    depth = np.asarray(depth, np.float32)
    K = np.asarray(intrinsics, np.float64)
    template, side = gripper_samples(gripper)
    backs = np.linspace(pregrasp_distance, 0.0, max(int(approach_checks), 2))
    # (N, P, 3) grasp-frame points at the final pose, then (N, A, P, 3) along the approach
    shift = (widths[:, None] / 2 + gripper.finger_thickness / 2) * side[None, :]
    local = np.repeat(template[None], len(poses), axis=0)
    local[:, :, 1] += shift
    local = local[:, None, :, :] - backs[None, :, None, None] * np.array([0.0, 0.0, 1.0])
    world_to_camera = invert(np.asarray(camera_to_world, np.float64))
    grasp_to_camera = np.einsum("ij,njk->nik", world_to_camera, poses)
    cam = np.einsum("nij,napj->napi", grasp_to_camera[:, :3, :3], local) + grasp_to_camera[:, None, None, :3, 3]
    z = cam[..., 2]
    in_front = z > 1e-6
    safe_z = np.where(in_front, z, 1.0)
    u = np.floor(cam[..., 0] * K[0, 0] / safe_z + K[0, 2]).astype(np.int64)
    v = np.floor(cam[..., 1] * K[1, 1] / safe_z + K[1, 2]).astype(np.int64)
    h, w = depth.shape
    inside = in_front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    observed = np.zeros(z.shape, np.float32)
    observed[inside] = depth[v[inside], u[inside]]
    counted = ~inside | (observed > 0)
    unseen = ~inside | ((observed > 0) & (z > observed + depth_margin))
    n_counted = counted.sum(axis=2)  # (N, A)
    n_unseen = unseen.sum(axis=2)
    return np.where(n_counted > 0, n_unseen / np.maximum(n_counted, 1), 0.0).max(axis=1)
