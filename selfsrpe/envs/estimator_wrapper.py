"""A gymnasium wrapper that adds an estimator's pose/size/shape estimates to every observation.

``obs["estimate"]`` (a ``gymnasium.spaces.Dict``), per observation slot k < K (K =
``env.unwrapped.max_instances``), all float32, zeros in empty slots:

- ``rotation`` (K, 3, 3): NOCS -> camera rotation (camera: OpenCV);
- ``translation`` (K, 3): metres, camera frame;
- ``scale`` (K,): bounding-box diagonal, metres (``p_cam = scale * rotation @ p_nocs + translation``);
- ``size`` (K, 3): NOCS-frame box extents (norm 1);
- ``shape`` (K, M, 3): the NOCS-frame shape the pose was fitted to, resampled to M points
  (``resample_shape``: a fixed index pattern, no randomness): ``InstanceEstimate.posed_shape``
  when the estimator posed another shape than its reconstruction (the shipped network poses the
  prior: the whole prior by default, or the 256 points its pose was fitted to with
  ``NetworkEstimatorConfig.dense_posed_shape`` false), else ``InstanceEstimate.shape``, so that grasps
  planned on it agree with the pose;
- ``score`` (K,): the estimator's confidence, clipped to [0, 1].

Determinism: the estimator gets ``SceneObservation.index = scene_index(episode_key, step)``, a
31-bit integer hashed with ``SeedSequence([episode_key, step])``, where ``step`` counts the
``step`` calls since the last reset (0 at reset) and ``episode_key`` is the ``seed`` of the last
``reset(seed=...)`` that gave one, plus the number of seedless resets since it (0 before any seed).
So ``reset(seed=s)`` followed by the same actions reproduces every estimate, since the estimators
draw only from generators derived from ``(estimator seed, scene index, view, instance)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from selfsrpe.estimators.base import InstanceEstimate
from selfsrpe.envs.observation_bridge import scene_from_observation, valid_slots

#: The env oracle's names: the truth's pose with the true shape, the category prior, or the
#: prior stretched to the true box (``EnvOracleEstimator.shape_source``).
ORACLE_NAMES = {"oracle": "truth", "oracle_prior": "prior", "oracle_prior_box": "prior_box"}

#: Points per instance of ``obs["estimate"]["shape"]`` unless configured otherwise.
DEFAULT_SHAPE_POINTS = 1024


def scene_index(episode_key: int, step: int) -> int:
    """The estimator's scene index of step ``step`` of episode ``episode_key`` (both >= 0)."""
    state = np.random.SeedSequence([int(episode_key), int(step)]).generate_state(1, np.uint32)[0]
    return int(state) >> 1


def resample_shape(shape: np.ndarray, num_points: int) -> np.ndarray:
    """(num_points, 3) float32 from an (N, 3) shape: rows ``(i * N) // num_points``, an even stride
    when N >= num_points and each row repeated when N < num_points; zeros when N = 0."""
    shape = np.asarray(shape, dtype=np.float32).reshape(-1, 3)
    if len(shape) == 0:
        return np.zeros((num_points, 3), dtype=np.float32)
    return shape[(np.arange(num_points) * len(shape)) // num_points]


def estimate_space(max_instances: int, shape_points: int = DEFAULT_SHAPE_POINTS) -> spaces.Dict:
    """The ``gymnasium.spaces.Dict`` of ``obs["estimate"]`` (see the module docstring)."""
    K, M, inf = max_instances, shape_points, np.inf
    f = np.float32
    return spaces.Dict({
        "rotation": spaces.Box(-1.0, 1.0, (K, 3, 3), f),
        "translation": spaces.Box(-inf, inf, (K, 3), f),
        "scale": spaces.Box(0.0, inf, (K,), f),
        "size": spaces.Box(0.0, inf, (K, 3), f),
        "shape": spaces.Box(-inf, inf, (K, M, 3), f),
        "score": spaces.Box(0.0, 1.0, (K,), f),
    })


def estimates_to_slots(estimates: list[InstanceEstimate], obs: dict, max_instances: int,
                       shape_points: int = DEFAULT_SHAPE_POINTS) -> dict[str, np.ndarray]:
    """Per-slot arrays of ``estimate_space`` from ``estimates`` (matched to the valid slots of
    ``obs`` by instance id; a valid slot with no estimate stays zero)."""
    K, M = max_instances, shape_points
    out = {
        "rotation": np.zeros((K, 3, 3), np.float32), "translation": np.zeros((K, 3), np.float32),
        "scale": np.zeros(K, np.float32), "size": np.zeros((K, 3), np.float32),
        "shape": np.zeros((K, M, 3), np.float32), "score": np.zeros(K, np.float32),
    }
    by_id = {int(e.instance_id): e for e in estimates}
    ids = np.asarray(obs["instance_ids"])
    for k in valid_slots(obs):
        e = by_id.get(int(ids[k]))
        if e is None:
            continue
        out["rotation"][k] = np.clip(e.rotation, -1.0, 1.0)
        out["translation"][k] = e.translation
        out["scale"][k] = max(e.scale, 0.0)
        out["size"][k] = np.maximum(e.size, 0.0)
        out["shape"][k] = resample_shape(e.box_shape, M)
        out["score"][k] = np.clip(e.score, 0.0, 1.0)
    return out


def resolve_estimator(estimator: Any, seed: int | None = None, config: str | Path | None = None):
    """An estimator object from ``estimator``: returned as is when it has ``estimate``; the name
    ``"oracle"`` gives ``EnvOracleEstimator`` (it reads the env's ground truth, not a dataset),
    ``"oracle_prior"`` and ``"oracle_prior_box"`` the same with the category prior as the shape,
    as it is or stretched to the true box (``EnvOracleEstimator(shape_source)``);
    any other name or path goes to ``selfsrpe.estimators.registry.make_estimator``."""
    if hasattr(estimator, "estimate"):
        return estimator
    if isinstance(estimator, (str, Path)):
        if str(estimator) in ORACLE_NAMES:
            from selfsrpe.envs.oracle import EnvOracleEstimator

            return EnvOracleEstimator(ORACLE_NAMES[str(estimator)])
        from selfsrpe.estimators.registry import make_estimator

        return make_estimator(str(estimator), seed=seed, config=config)
    raise TypeError(f"estimator {estimator!r}: accepted an object with estimate(scene, priors), "
                    f"{', '.join(repr(n) for n in ORACLE_NAMES)}, 'centroid', 'icp' or a Self-SRPE checkpoint path")


class EstimatorWrapper(gymnasium.Wrapper):
    """Runs ``estimator`` on every observation of ``env`` and adds ``obs["estimate"]``.

    Args:
        env: an env serving the ``simgen.envs`` observation dict, with ``env.unwrapped.priors``
            (category -> (Nr, 3) NOCS prior) and ``env.unwrapped.max_instances``.
        estimator: an object with ``estimate(scene, priors)`` or a name/path (``resolve_estimator``).
            One with ``update_info(info)`` (the oracle) gets each reset's and step's ``info`` first.
        shape_points: M, the points per instance of ``obs["estimate"]["shape"]``.
        seed, config: passed to ``make_estimator`` when ``estimator`` is a name.

    ``self.last_estimates`` holds the latest ``list[InstanceEstimate]`` (unpadded shapes).
    """

    def __init__(self, env: gymnasium.Env, estimator: Any = "centroid", shape_points: int = DEFAULT_SHAPE_POINTS,
                 seed: int | None = None, config: str | Path | None = None):
        super().__init__(env)
        self.estimator = resolve_estimator(estimator, seed=seed, config=config)
        self.max_instances = int(env.unwrapped.max_instances)
        self.shape_points = int(shape_points)
        if not isinstance(env.observation_space, spaces.Dict):
            raise TypeError(f"EstimatorWrapper: the env's observation_space is {env.observation_space!r}; "
                            "accepted a gymnasium.spaces.Dict (the simgen.envs observation)")
        if "estimate" in env.observation_space.spaces:
            raise ValueError("EstimatorWrapper: the observation already has an 'estimate' key (wrapped twice?)")
        self.observation_space = spaces.Dict({**env.observation_space.spaces,
                                              "estimate": estimate_space(self.max_instances, self.shape_points)})
        self._episode_key = 0
        self._step = 0
        self.last_estimates: list[InstanceEstimate] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._episode_key = int(seed) if seed is not None else self._episode_key + 1
        self._step = 0
        return self._add_estimate(obs, info), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._step += 1
        return self._add_estimate(obs, info), reward, terminated, truncated, info

    @property
    def scene_index(self) -> int:
        """The scene index the estimator got for the current observation."""
        return scene_index(self._episode_key, self._step)

    def _add_estimate(self, obs: dict, info: dict) -> dict:
        if hasattr(self.estimator, "update_info"):
            self.estimator.update_info(info)
        scene = scene_from_observation(obs, self.scene_index)
        observed = len(scene.views[0].instance_ids) > 0
        estimates = self.estimator.estimate(scene, self.env.unwrapped.priors)[0] if observed else []
        self.last_estimates = list(estimates)
        return {**obs, "estimate": estimates_to_slots(self.last_estimates, obs, self.max_instances, self.shape_points)}
