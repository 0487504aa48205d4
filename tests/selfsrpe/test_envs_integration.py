"""The estimator side on the real grasping env (skipped until ``simgen.envs.grasp_env`` exists).

One tiny episode each: the wrapped observation stays in its space, estimates replay from the
reset seed, the policy's action is in the action space and the env accepts it.
"""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
pytest.importorskip("simgen.envs.grasp_env")

import simgen.envs  # noqa: E402,F401  (registers the ids)
from selfsrpe.envs import BestGraspPolicy, EstimatorWrapper, MissingGroundTruthError  # noqa: E402


@pytest.fixture(scope="module")
def plain_env():
    env = gymnasium.make("simgen/TabletopGrasp-v0")
    yield env
    env.close()


def test_centroid_estimator_drives_the_env_without_ground_truth(plain_env):
    env = EstimatorWrapper(plain_env, "centroid", shape_points=256)
    obs, info = env.reset(seed=0)
    assert "ground_truth" not in info
    assert env.observation_space.contains(obs)
    again, _ = env.reset(seed=0)
    for key in obs["estimate"]:
        np.testing.assert_array_equal(obs["estimate"][key], again["estimate"][key])
    choice = BestGraspPolicy.from_env(env)(again)
    assert env.action_space.contains(choice.action)
    obs, reward, terminated, truncated, info = env.step(choice.action)
    assert env.observation_space.contains(obs)
    assert info["outcome"] in {"success", "collision_pregrasp", "collision_approach", "empty", "slipped"}


def test_oracle_needs_ground_truth(plain_env):
    with pytest.raises(MissingGroundTruthError, match="ground_truth=True"):
        EstimatorWrapper(plain_env, "oracle").reset(seed=0)


def test_oracle_estimates_are_the_ground_truth():
    env = EstimatorWrapper(gymnasium.make("simgen/TabletopGrasp-v0", ground_truth=True), "oracle", shape_points=256)
    obs, info = env.reset(seed=0)
    truth = info["ground_truth"]
    n = len(truth["instance_ids"])
    assert n == int(obs["valid"].sum())
    np.testing.assert_allclose(obs["estimate"]["translation"][:n], truth["translation"], atol=1e-5)
    np.testing.assert_allclose(obs["estimate"]["scale"][:n], truth["scale"], rtol=1e-5)
    choice = BestGraspPolicy.from_env(env)(obs)
    assert choice.feasible and env.action_space.contains(choice.action)
    env.close()
