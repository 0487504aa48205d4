"""Object-frame grasps to world actions, and the checks against the observed scene."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

from selfsrpe.envs.action_adapter import GraspActionAdapter, action_to_pose, pose_to_action, scene_cloud
from selfsrpe.envs.grasp_sets import GraspSet
from simgen.envs.gripper_geometry import FRANKA_LIKE
from simgen.transforms import make_transform

ACTION_SPACE = spaces.Box(np.array([-1, -1, 0, -4, -4, -4, 0], np.float32),
                          np.array([1, 1, 1, 4, 4, 4, 0.08], np.float32))
#: A camera 1 m above the world origin looking straight down (OpenCV: y down in the image).
LOOKING_DOWN = make_transform(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 1.0])
TOPDOWN = np.stack([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]], axis=1)  # columns x = y × z, y, z


def observation(rotation=np.eye(3), translation=np.zeros(3), camera_to_world=LOOKING_DOWN, depth=None) -> dict:
    """A one-slot wrapped observation holding only what the adapter reads."""
    return {
        "camera_to_world": camera_to_world.astype(np.float32),
        "intrinsics": np.array([[100.0, 0, 1.0], [0, 100.0, 1.0], [0, 0, 1]], np.float32),
        "depth": np.zeros((3, 3), np.float32) if depth is None else depth,
        "valid": np.array([1], np.int8), "instance_ids": np.array([1], np.int32), "categories": np.array([3]),
        "estimate": {"rotation": rotation[None].astype(np.float32), "translation": translation[None].astype(np.float32),
                     "scale": np.array([0.1], np.float32), "score": np.array([1.0], np.float32)},
    }


def one_grasp(pose: np.ndarray, width: float = 0.06) -> GraspSet:
    return GraspSet(pose[None], np.array([width]), np.array([1.0]), np.array([0.03]), np.array([10]), np.array([1.0]))


def test_object_grasp_maps_through_a_known_pose_exactly():
    # Estimate: the object turned 90 degrees about the camera z, 0.8 m in front of the camera.
    rz90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    obs = observation(rz90, np.array([0.1, 0.2, 0.8]))
    # Grasp 5 cm along the object's y, approaching along its -z, closing along its x.
    grasp = make_transform(np.stack([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]], axis=1), [0, 0.05, 0])
    action = GraspActionAdapter(ACTION_SPACE).action(obs, 0, 0, grasps=one_grasp(grasp, 0.06))
    assert action.dtype == np.float32 and ACTION_SPACE.contains(action)
    # camera: Rz90 (0, 0.05, 0) + t = (0.05, 0.2, 0.8); world: (x, -y, 1 - z) = (0.05, -0.2, 0.2).
    np.testing.assert_allclose(action[:3], [0.05, -0.2, 0.2], atol=1e-6)
    assert action[6] == pytest.approx(0.06)
    pose, width = action_to_pose(action)
    # Object -z -> camera -z -> world +z (the camera looks down); object x -> camera y -> world -y.
    np.testing.assert_allclose(pose[:3, 2], [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(pose[:3, 1], [0, -1, 0], atol=1e-6)
    np.testing.assert_allclose(pose, LOOKING_DOWN @ make_transform(rz90, [0.1, 0.2, 0.8]) @ grasp, atol=1e-6)


def test_pose_action_round_trip():
    pose = make_transform(TOPDOWN, [0.1, -0.2, 0.3])
    back, width = action_to_pose(pose_to_action(pose, 0.05))
    np.testing.assert_allclose(back, pose, atol=1e-6)
    assert width == pytest.approx(0.05)


def test_scene_cloud_back_projects_depth_to_the_world():
    depth = np.zeros((3, 3), np.float32)
    depth[1, 2] = 0.5  # one pixel right of the principal point (1, 1), half a metre away
    cloud = scene_cloud(observation(depth=depth))
    np.testing.assert_allclose(cloud, [[0.005, 0.0, 0.5]], atol=1e-6)


def grid(xs, ys, zs) -> np.ndarray:
    return np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), -1).reshape(-1, 3)


def test_collision_filter_rejects_a_finger_sweeping_through_a_wall_and_keeps_free_space():
    adapter = GraspActionAdapter(ACTION_SPACE)
    pose = make_transform(TOPDOWN, [0.0, 0.0, 0.10])  # top-down, closing along world x
    width = 0.06
    # Grasp y = world x: the +y finger's inner face at x = 0.03, its outer face at 0.04.
    wall = grid([0.035], np.linspace(-0.05, 0.05, 21), np.linspace(0.0, 0.3, 61))
    assert adapter.reject_reason(pose, width, wall) == "collision"
    # A shelf above the final palm but in the approach's path is hit on the way in only.
    shelf = grid(np.linspace(-0.05, 0.05, 21), np.linspace(-0.05, 0.05, 21), [0.20])
    f = adapter.feasibility
    q = shelf - pose[:3, 3]
    assert not FRANKA_LIKE.points_inside(q @ pose[:3, :3], width, f.collision_margin).any()
    assert adapter.reject_reason(pose, width, shelf) == "collision"
    # Free space: a wall beyond the palm (half width 0.1 m) and the object between the pads.
    far_wall = grid([0.12], np.linspace(-0.05, 0.05, 21), np.linspace(0.0, 0.3, 61))
    between = grid(np.linspace(-0.02, 0.02, 9), np.linspace(-0.005, 0.005, 3), np.linspace(0.0, 0.11, 23))
    assert adapter.reject_reason(pose, width, np.concatenate([far_wall, between])) is None
    # A few stray points are tolerated.
    stray = wall[:f.collision_tolerance] * [1, 1, 0] + [0, 0, 0.1]
    assert adapter.collision_count(pose, width, stray) <= f.collision_tolerance
    assert adapter.reject_reason(pose, width, stray) is None


def test_approach_from_below_and_under_the_table_are_rejected():
    adapter = GraspActionAdapter(ACTION_SPACE)
    from_below = make_transform(TOPDOWN @ np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.10])
    assert adapter.reject_reason(from_below, 0.06, None) == "from_below"
    low = make_transform(TOPDOWN, [0.0, 0.0, 0.005])  # fingertips 5 mm under the table top
    assert adapter.reject_reason(low, 0.06, None) == "below_table"
    far = make_transform(TOPDOWN, [2.0, 0.0, 0.10])
    assert adapter.reject_reason(far, 0.06, None) == "outside_action_space"
    assert adapter.reject_reason(make_transform(TOPDOWN, [0.0, 0.0, 0.10]), 0.06, None) is None
