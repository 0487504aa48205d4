"""Policies on a wrapped fake env: the estimate-driven best grasp and the pose-free floor."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces
from envs_fixtures import FakeGraspEnv

from selfsrpe.envs import BestGraspPolicy, EstimatorWrapper, action_to_pose, centroid_topdown_action
from selfsrpe.geometry.transforms import rotation_angle
from simgen.transforms import apply


def world_clouds(obs):
    valid = obs["valid"].astype(bool)
    return [apply(obs["camera_to_world"].astype(np.float64), p.astype(np.float64)) for p in obs["points"][valid]]


def test_best_grasp_with_the_oracle_is_feasible_and_on_a_can():
    env = EstimatorWrapper(FakeGraspEnv(ground_truth=True), "oracle", shape_points=512)
    obs, _ = env.reset(seed=0)
    choice = BestGraspPolicy.from_env(env)(obs)
    assert choice.feasible and choice.fallback is None
    assert env.action_space.contains(choice.action)
    pose, width = action_to_pose(choice.action)
    centre = env.unwrapped.centres[choice.instance_id - 1]
    # The TCP is on the chosen can (6 cm wide, 10 cm tall) and the approach is not from below.
    assert np.linalg.norm(pose[:2, 3] - centre[:2]) < 0.04
    assert pose[2, 2] <= 0.3
    assert 0.06 <= width <= env.unwrapped.gripper.max_opening + 1e-6


def test_best_grasp_falls_back_when_every_grasp_collides():
    env = EstimatorWrapper(FakeGraspEnv(ground_truth=True), "oracle", shape_points=256)
    obs, _ = env.reset(seed=0)
    policy = BestGraspPolicy.from_env(env)
    policy.adapter.feasibility = type(policy.adapter.feasibility)(collision_tolerance=-1)  # any point collides
    choice = policy(obs)
    assert not choice.feasible and choice.fallback == "ignore_cloud"
    assert env.action_space.contains(choice.action)
    obs["valid"][:] = 0
    assert policy(obs).fallback == "no_instance"


def test_centroid_topdown_closes_across_the_narrow_direction():
    env = FakeGraspEnv(num_objects=1)
    obs, _ = env.reset(seed=4)
    cloud = world_clouds(obs)[0]
    action = centroid_topdown_action(obs, action_space=env.action_space)
    assert env.action_space.contains(action)
    pose, width = action_to_pose(action)
    np.testing.assert_allclose(pose[:3, 2], [0, 0, -1], atol=1e-6)
    np.testing.assert_allclose(pose[:2, 3], cloud[:, :2].mean(0), atol=1e-6)
    assert pose[2, 3] == np.float32(cloud[:, 2].max() - 0.02)
    assert width == np.float32(env.gripper.max_opening)
    # An elongated cloud: along world x, so the fingers close along world y.
    stretched = dict(obs)
    stretched["points"] = obs["points"].copy()
    world = cloud * [4.0, 1.0, 1.0]
    stretched["points"][0] = apply(np.linalg.inv(obs["camera_to_world"].astype(np.float64)), world)
    pose, _ = action_to_pose(centroid_topdown_action(stretched))
    assert abs(pose[1, 1]) > 0.99


def test_avoided_grasps_are_not_chosen_again():
    env = EstimatorWrapper(FakeGraspEnv(ground_truth=True), "oracle", shape_points=256)
    obs, _ = env.reset(seed=0)
    policy = BestGraspPolicy.from_env(env)
    first = policy(obs)
    second = policy(obs, avoid=[first.grasp_to_world])
    assert second.feasible
    assert (second.slot, second.grasp_index) != (first.slot, first.grasp_index)
    moved = np.linalg.norm(second.grasp_to_world[:3, 3] - first.grasp_to_world[:3, 3])
    turned = rotation_angle(second.grasp_to_world[:3, :3].T @ first.grasp_to_world[:3, :3])
    assert moved > policy.avoid_distance or turned > policy.avoid_angle


def test_grasps_avoided_on_an_instance_are_skipped_in_its_object_frame():
    """A grasp that failed on an instance (``grasp_to_object``) is not chosen again on it: the
    comparison is in the estimate's object frame, so it holds wherever the object has moved;
    other instances' avoid lists do not affect it."""
    env = EstimatorWrapper(FakeGraspEnv(ground_truth=True), "oracle", shape_points=256)
    obs, _ = env.reset(seed=0)
    policy = BestGraspPolicy.from_env(env)
    first = policy(obs)
    grasps = policy.adapter.grasp_set(obs, first.slot)
    np.testing.assert_allclose(first.grasp_to_object, grasps.poses[first.grasp_index])
    np.testing.assert_allclose(first.grasp_to_world,
                               policy.adapter.world_poses(obs, first.slot, grasps)[first.grasp_index])
    other = policy(obs, avoid_on_instance={first.instance_id: [first.grasp_to_object]})
    assert other.feasible
    assert (other.slot, other.grasp_index) != (first.slot, first.grasp_index)
    if other.slot == first.slot:
        turned = rotation_angle(other.grasp_to_object[:3, :3].T @ first.grasp_to_object[:3, :3])
        shifted = np.linalg.norm(other.grasp_to_object[:3, 3] - first.grasp_to_object[:3, 3])
        assert shifted > policy.avoid_distance or turned > policy.avoid_angle
    # The same object-frame pose listed under an id that is not in the scene changes nothing.
    unrelated = policy(obs, avoid_on_instance={first.instance_id + 100: [first.grasp_to_object]})
    assert (unrelated.slot, unrelated.grasp_index) == (first.slot, first.grasp_index)


def test_best_grasp_keeps_clear_of_the_other_estimated_shapes():
    """Another instance's estimated shape (not in the depth image: its hidden side) put where the
    chosen grasp's finger goes: the policy picks another grasp, unless that check is off."""
    env = EstimatorWrapper(FakeGraspEnv(ground_truth=True), "oracle", shape_points=256)
    obs, _ = env.reset(seed=0)
    policy = BestGraspPolicy.from_env(env)
    first = policy(obs)
    other = next(int(s) for s in np.flatnonzero(obs["valid"]) if s != first.slot)
    finger = first.grasp_to_world[:3, 3] + first.grasp_to_world[:3, 1] * (first.width / 2 + 0.005)
    moved = {**obs, "estimate": {k: np.array(v, copy=True) for k, v in obs["estimate"].items()}}
    estimate = moved["estimate"]
    shape = estimate["shape"][other].astype(np.float64) * float(estimate["scale"][other])
    centre_camera = estimate["rotation"][other].astype(np.float64) @ shape.mean(axis=0)
    finger_camera = apply(np.linalg.inv(obs["camera_to_world"].astype(np.float64)), finger[None])[0]
    estimate["translation"][other] = finger_camera - centre_camera
    second = policy(moved)
    assert second.feasible and second.fallback is None
    assert not np.allclose(second.grasp_to_world, first.grasp_to_world)
    policy.adapter.feasibility = type(policy.adapter.feasibility)(shape_collision_tolerance=None)
    np.testing.assert_allclose(policy(moved).grasp_to_world, first.grasp_to_world)


def test_planner_config_loads_from_yaml_and_sets_the_policy(tmp_path):
    from selfsrpe.envs.planner_config import PlannerConfig, load_planner_config
    from simgen.config import ConfigError

    path = tmp_path / "planner.yaml"
    path.write_text("grasp_set: {min_antipodal: 0.7, lateral_step: 0.01}\nfeasibility: {topdown_weight: 1.0}\n"
                    "vertical_approach: true\nvertical_ring: 4\nmax_cloud_checks: 50\n")
    planner = load_planner_config(path)
    assert planner.grasp_set.min_antipodal == 0.7 and planner.grasp_set.lateral_step == 0.01
    assert planner.grasp_set.reach == PlannerConfig().grasp_set.reach  # the rest keep their defaults
    assert load_planner_config(None) == PlannerConfig()
    space = spaces.Box(-1.0, 1.0, (7,), np.float32)

    class Env:
        action_space = space
        unwrapped = None

    policy = BestGraspPolicy.from_env(Env(), planner=planner)
    assert policy.adapter.grasp_config == planner.grasp_set
    assert policy.adapter.feasibility.topdown_weight == 1.0
    assert policy.adapter.vertical_approach and policy.max_cloud_checks == 50
    assert len(policy.adapter.world_directions) == 5  # straight down and a ring of 4
    assert BestGraspPolicy.from_env(Env(), planner=planner, max_cloud_checks=7).max_cloud_checks == 7
    path.write_text("grasp_set: {min_antipodal: 0.7}\nfeasability: {}\n")
    with pytest.raises(ConfigError, match="unknown key 'feasability'"):
        load_planner_config(path)
    with pytest.raises(ConfigError, match="max_cloud_checks"):
        PlannerConfig(max_cloud_checks=0)
    with pytest.raises(ConfigError, match="vertical_ring_angle"):
        PlannerConfig(vertical_ring_angle=95.0)


def test_world_approach_directions_are_straight_down_and_a_ring_at_the_angle():
    from selfsrpe.envs.action_adapter import world_approach_directions

    directions = world_approach_directions(6, 25.0)
    assert directions.shape == (7, 3)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0)
    np.testing.assert_allclose(directions[0], [0.0, 0.0, -1.0])
    np.testing.assert_allclose(np.degrees(np.arccos(-directions[1:, 2])), 25.0)
    azimuths = np.degrees(np.arctan2(directions[1:, 1], directions[1:, 0])) % 360
    np.testing.assert_allclose(np.sort(azimuths), np.arange(6) * 60.0, atol=1e-9)
    assert world_approach_directions(0, 25.0).shape == (1, 3)
    with pytest.raises(ValueError, match="ring"):
        world_approach_directions(-1, 25.0)
    with pytest.raises(ValueError, match="angle"):
        world_approach_directions(6, 90.0)


def test_vertical_approach_gives_a_tilted_can_grasps_from_straight_above():
    from scipy.spatial.transform import Rotation

    from selfsrpe.envs.grasp_sets import GraspSetConfig

    env = EstimatorWrapper(FakeGraspEnv(ground_truth=True), "oracle", shape_points=512)
    obs, _ = env.reset(seed=0)
    slot = int(np.flatnonzero(obs["valid"])[0])
    # Tilt the can's estimate 35 degrees about world x, about its own centre: none of the object
    # frame's fixed directions (axes, cube diagonals) is then within 10 degrees of world down.
    C = obs["camera_to_world"][:3, :3].astype(np.float64)
    tilt = Rotation.from_euler("x", 35, degrees=True).as_matrix()
    R = obs["estimate"]["rotation"][slot].astype(np.float64)
    obs["estimate"]["rotation"][slot] = (C.T @ tilt @ C @ R).astype(np.float32)

    unfiltered = GraspSetConfig(min_antipodal=None)  # near its top rim, a pinch also meets the top face

    def steepest(policy) -> float:
        adapter = policy.adapter
        poses = adapter.world_poses(obs, slot, adapter.grasp_set(obs, slot))
        return float(np.degrees(np.arccos(np.clip(-poses[:, 2, 2], -1, 1))).min())  # approach angle to down

    assert steepest(BestGraspPolicy.from_env(env, grasp_config=unfiltered, vertical_approach=False)) > 10.0
    assert steepest(BestGraspPolicy.from_env(env, grasp_config=unfiltered)) < 0.05  # float32 rotations
    assert steepest(BestGraspPolicy.from_env(env, grasp_config=unfiltered, vertical_ring=0)) < 0.05
