"""Grasp sets from the estimated shape joined by the instance's observed points."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from envs_fixtures import FakeGraspEnv
from scipy.spatial import cKDTree

from selfsrpe.envs import EstimatorWrapper
from selfsrpe.envs.action_adapter import GraspActionAdapter, observed_in_nocs
from selfsrpe.envs.grasp_sets import GraspSetConfig
from simgen.config import ConfigError
from simgen.transforms import apply, invert


def oracle_observation():
    env = EstimatorWrapper(FakeGraspEnv(ground_truth=True), "oracle", shape_points=256)
    obs, _ = env.reset(seed=0)
    return env, obs


def test_observed_points_come_into_the_estimate_nocs_frame_without_their_padding():
    env, obs = oracle_observation()
    estimate = obs["estimate"]
    nocs = observed_in_nocs(obs, 0, 10_000)
    assert nocs.shape == (env.unwrapped.n0, 3)
    # the oracle's frame: every observed point lies on the true can (its shape: 256 points ~1 cm apart)
    gap = cKDTree(estimate["shape"][0] * estimate["scale"][0]).query(nocs * estimate["scale"][0])[0]
    assert np.median(gap) < 0.008
    back = nocs * estimate["scale"][0] @ estimate["rotation"][0].T + estimate["translation"][0]
    np.testing.assert_allclose(back, obs["points"][0], atol=1e-5)
    padded = {**obs, "points": obs["points"].copy()}
    padded["points"][0, 100:] = 0.0
    assert observed_in_nocs(padded, 0, 10_000).shape == (100, 3)
    assert observed_in_nocs(padded, 0, 30).shape == (30, 3)


def moved_estimate(obs: dict, slot: int, shift_world: np.ndarray) -> dict:
    """``obs`` with slot ``slot``'s estimate moved by ``shift_world`` (3,), metres, in the world."""
    moved = {**obs, "estimate": {k: np.array(v, copy=True) for k, v in obs["estimate"].items()}}
    world_to_camera = invert(obs["camera_to_world"].astype(np.float64))
    moved["estimate"]["translation"][slot] += (world_to_camera[:3, :3] @ shift_world).astype(np.float32)
    return moved


def observed_in_fingers(adapter: GraspActionAdapter, obs: dict, slot: int, margin: float) -> np.ndarray:
    """(G,) how many of the slot's observed points lie in its grasps' boxes, grown by ``margin``,
    at the final pose."""
    grasps = adapter.grasp_set(obs, slot)
    poses = adapter.world_poses(obs, slot, grasps)
    points = apply(obs["camera_to_world"].astype(np.float64), obs["points"][slot].astype(np.float64))
    return np.array([adapter.gripper.points_inside(apply(invert(p), points), w, margin).sum()
                     for p, w in zip(poses, grasps.widths)])


def test_the_observed_surface_keeps_the_fingers_clear_of_an_estimate_that_sits_off_it():
    """The oracle's estimate of a 6 cm can moved 8 mm sideways: grasps made from the estimate alone put
    fingers on the can the camera saw; with the observed points joined, none comes within the
    grasp set's collision margin of them."""
    env, obs = oracle_observation()
    moved = moved_estimate(obs, 0, np.array([0.008, 0.0, 0.0]))
    # without the antipodal limit, which leaves few grasps of this coarse can either way
    alone = GraspActionAdapter.from_env(env, grasp_config=GraspSetConfig(observed_points=0, min_antipodal=None))
    joined = GraspActionAdapter.from_env(env, grasp_config=GraspSetConfig(observed_points=512, min_antipodal=None))
    margin = GraspSetConfig().collision_margin
    assert observed_in_fingers(alone, moved, 0, margin).max() > 0
    hits = observed_in_fingers(joined, moved, 0, margin)
    assert len(hits) > 0 and hits.max() == 0


def test_observed_points_far_from_the_estimate_are_left_out():
    """A mask that bled onto something 5 cm above the can: those points stay out of the shape the
    grasps are made from (they would set the grasps' depth); the rest of the cloud joins it."""
    env, obs = oracle_observation()
    bled = {**obs, "points": obs["points"].copy()}
    up_in_camera = invert(obs["camera_to_world"].astype(np.float64))[:3, :3] @ np.array([0.0, 0.0, 1.0])
    bled["points"][0, :20] += (0.05 * up_in_camera).astype(np.float32)
    estimated = obs["estimate"]["shape"][0]
    shape = GraspActionAdapter.from_env(env, grasp_config=GraspSetConfig(observed_points=512)).grasp_shape(bled, 0)
    np.testing.assert_array_equal(shape[:len(estimated)], estimated)
    joined = shape[len(estimated):]
    assert len(joined) == env.unwrapped.n0 - 20
    np.testing.assert_allclose(joined, observed_in_nocs(bled, 0, 10_000)[20:])
    loose = GraspActionAdapter.from_env(env, grasp_config=GraspSetConfig(observed_points=512, observed_max_gap=1.0))
    assert len(loose.grasp_shape(bled, 0)) == len(estimated) + env.unwrapped.n0
    np.testing.assert_array_equal(GraspActionAdapter.from_env(env).grasp_shape(bled, 0), estimated)  # the default


def test_grasp_set_config_rejects_bad_observed_settings():
    with pytest.raises(ConfigError, match="observed_points"):
        GraspSetConfig(observed_points=-1)
    with pytest.raises(ConfigError, match="observed_max_gap"):
        GraspSetConfig(observed_max_gap=0.0)


def test_the_shipped_planner_file_joins_the_observed_points():
    from pathlib import Path

    from selfsrpe.envs.planner_config import load_planner_config

    planner = load_planner_config(Path(__file__).resolve().parents[2] / "configs" / "planner_observed.yaml")
    assert planner.grasp_set.observed_points == 512
    assert dataclasses.replace(planner.grasp_set, observed_points=0) == GraspSetConfig()
