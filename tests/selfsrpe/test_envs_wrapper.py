"""EstimatorWrapper: estimates inside their space, reproducible from reset(seed), with and
without ground truth; the env oracle needs ground_truth=True."""

from __future__ import annotations

import numpy as np
import pytest
from envs_fixtures import FakeGraspEnv
from gymnasium.utils.env_checker import check_env

from selfsrpe.envs import EnvOracleEstimator, EstimatorWrapper, MissingGroundTruthError, scene_index
from selfsrpe.envs.estimator_wrapper import resample_shape


class RecordingEstimator:
    """Records the scene indices it is asked for; a seeded random score per instance."""

    name = "recording"

    def __init__(self):
        self.indices = []

    def estimate(self, scene, priors):
        self.indices.append(scene.index)
        out = []
        for v, view in enumerate(scene.views):
            from selfsrpe.estimators.base import InstanceEstimate
            from selfsrpe.randomness import item_rng

            out.append([InstanceEstimate(int(i), str(c), np.eye(3), p.mean(0), 0.1, np.ones(3) / np.sqrt(3),
                                         priors[str(c)][:50], score=item_rng(0, scene.index, v, int(i)).uniform())
                        for i, c, p in zip(view.instance_ids, view.categories, view.points)])
        return out


def test_centroid_estimates_without_ground_truth_lie_in_the_space():
    env = EstimatorWrapper(FakeGraspEnv(ground_truth=False), "centroid", shape_points=64)
    obs, info = env.reset(seed=1)
    assert "ground_truth" not in info
    assert env.observation_space.contains(obs)
    estimate = obs["estimate"]
    assert estimate["shape"].shape == (4, 64, 3) and estimate["rotation"].dtype == np.float32
    valid = obs["valid"].astype(bool)
    # Centroid estimator: translation = the partial cloud's centroid, identity rotation.
    np.testing.assert_allclose(estimate["translation"][valid], obs["points"][valid].mean(axis=1), atol=1e-5)
    np.testing.assert_allclose(estimate["rotation"][valid], np.broadcast_to(np.eye(3), (2, 3, 3)))
    for key, value in estimate.items():
        assert not np.any(value[~valid]), key  # zeros in empty slots
    obs, *_ = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)


@pytest.mark.filterwarnings("ignore::UserWarning")  # the checker's advice on unbounded boxes and wrappers
def test_wrapped_env_passes_the_gymnasium_checker():
    check_env(EstimatorWrapper(FakeGraspEnv(), "centroid", shape_points=32), skip_render_check=True)


def test_estimates_reproduce_from_the_reset_seed():
    recorder = RecordingEstimator()
    env = EstimatorWrapper(FakeGraspEnv(), recorder, shape_points=32)
    first, _ = env.reset(seed=5)
    after_step, *_ = env.step(env.action_space.sample())
    env.reset(seed=6)
    again, _ = env.reset(seed=5)
    assert recorder.indices == [scene_index(5, 0), scene_index(5, 1), scene_index(6, 0), scene_index(5, 0)]
    assert len(set(recorder.indices[:3])) == 3
    for key in first["estimate"]:
        np.testing.assert_array_equal(first["estimate"][key], again["estimate"][key])
    # Seedless resets continue from the last seed: reset(5), reset() is the episode key 6.
    env.reset()
    assert recorder.indices[-1] == scene_index(6, 0)


def test_oracle_reads_ground_truth_and_needs_the_flag():
    env = EstimatorWrapper(FakeGraspEnv(ground_truth=True), "oracle", shape_points=128)
    assert isinstance(env.estimator, EnvOracleEstimator)
    obs, info = env.reset(seed=2)
    truth = info["ground_truth"]
    n = len(truth["instance_ids"])
    np.testing.assert_allclose(obs["estimate"]["translation"][:n], truth["translation"], atol=1e-6)
    np.testing.assert_allclose(obs["estimate"]["rotation"][:n], truth["rotation"], atol=1e-6)
    np.testing.assert_allclose(obs["estimate"]["shape"][0], resample_shape(truth["dense_points"][0], 128))
    assert np.all(obs["estimate"]["score"][:n] == 1.0)

    with pytest.raises(MissingGroundTruthError, match="ground_truth=True"):
        EstimatorWrapper(FakeGraspEnv(ground_truth=False), "oracle").reset(seed=2)


def test_oracle_prior_keeps_the_true_pose_and_reports_the_category_prior():
    fake = FakeGraspEnv(ground_truth=True)
    # priors unlike the instances (the fake env's instances are its priors)
    fake.priors = {c: (p * np.array([1.0, 0.5, 0.8], np.float32)) for c, p in fake.priors.items()}
    env = EstimatorWrapper(fake, "oracle_prior", shape_points=128)
    assert env.estimator.shape_source == "prior"
    obs, info = env.reset(seed=2)
    truth, priors = info["ground_truth"], env.unwrapped.priors
    n = len(truth["instance_ids"])
    np.testing.assert_allclose(obs["estimate"]["rotation"][:n], truth["rotation"], atol=1e-6)
    np.testing.assert_allclose(obs["estimate"]["scale"][:n], truth["scale"], atol=1e-6)
    for k in range(n):
        category = str(env.last_estimates[k].category)
        prior = np.asarray(priors[category])
        np.testing.assert_allclose(obs["estimate"]["shape"][k], resample_shape(prior, 128), atol=1e-6)
        extent = prior.max(0) - prior.min(0)
        np.testing.assert_allclose(obs["estimate"]["size"][k], extent / np.linalg.norm(extent), atol=1e-6)
    assert not np.allclose(obs["estimate"]["shape"][0], resample_shape(truth["dense_points"][0], 128))
    with pytest.raises(ValueError, match="shape_source 'mesh'"):
        EnvOracleEstimator("mesh")


def test_resample_shape_is_fixed_size_and_deterministic():
    shape = np.arange(30, dtype=np.float32).reshape(10, 3)
    np.testing.assert_array_equal(resample_shape(shape, 5), shape[[0, 2, 4, 6, 8]])
    np.testing.assert_array_equal(resample_shape(shape, 20), np.repeat(shape, 2, axis=0))
    assert not resample_shape(np.zeros((0, 3)), 4).any()


def test_slots_carry_the_shape_the_pose_was_fitted_to():
    # A network that posed the prior (posed_shape) and reconstructed another shape: grasps are
    # planned on the slot's shape, so it must be the posed one; without posed_shape, the shape.
    from selfsrpe.envs.estimator_wrapper import estimates_to_slots
    from selfsrpe.estimators.base import InstanceEstimate

    obs = {"valid": np.array([1, 1, 0], bool), "instance_ids": np.array([4, 7, 0], np.int32)}
    reconstruction = np.full((8, 3), 0.3, np.float32)
    prior = np.tile(np.array([[0.0, 0.1, -0.1]], np.float32), (8, 1))
    estimates = [InstanceEstimate(4, "mug", np.eye(3), np.zeros(3), 0.2, np.ones(3) / np.sqrt(3), reconstruction,
                                  posed_shape=prior),
                 InstanceEstimate(7, "can", np.eye(3), np.zeros(3), 0.2, np.ones(3) / np.sqrt(3), reconstruction)]
    slots = estimates_to_slots(estimates, obs, 3, 8)
    np.testing.assert_array_equal(slots["shape"][0], prior)
    np.testing.assert_array_equal(slots["shape"][1], reconstruction)
    assert not slots["shape"][2].any()


def test_oracle_prior_box_stretches_the_prior_to_the_true_box():
    fake = FakeGraspEnv(ground_truth=True)
    # priors that no per-axis stretch turns into the instances (the fake env's instances are its priors)
    fake.priors = {c: p + np.stack([0.5 * p[:, 1] ** 2, np.zeros(len(p)), 0.3 * p[:, 0] ** 2], 1).astype(np.float32)
                   for c, p in fake.priors.items()}
    env = EstimatorWrapper(fake, "oracle_prior_box", shape_points=128)
    obs, info = env.reset(seed=2)
    truth = info["ground_truth"]
    for k, estimate in enumerate(env.last_estimates):
        j = list(truth["instance_ids"]).index(estimate.instance_id)
        dense = np.asarray(truth["dense_points"][j])
        np.testing.assert_allclose(estimate.shape.min(0), dense.min(0), atol=1e-6)
        np.testing.assert_allclose(estimate.shape.max(0), dense.max(0), atol=1e-6)
        np.testing.assert_allclose(estimate.size, truth["size"][j], atol=1e-6)
        np.testing.assert_allclose(estimate.rotation, truth["rotation"][j], atol=1e-6)
        assert len(estimate.shape) == len(fake.priors[estimate.category])
        assert not np.allclose(np.sort(estimate.shape, axis=0), np.sort(dense, axis=0), atol=1e-3)
