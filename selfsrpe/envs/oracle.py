"""The env oracle: estimates that are the simulator's ground truth, for upper-bound grasping runs.

It reads ``info["ground_truth"]``, which a ``simgen.envs`` env returns only when it was made with
``ground_truth=True``; ``EstimatorWrapper`` hands it every reset's and step's ``info`` through
``update_info`` before asking for estimates. Ground truth is labelled oracle knowledge (DESIGN.md,
the self-supervision boundary): never train on it.
"""

from __future__ import annotations

import numpy as np

from selfsrpe.estimators.base import InstanceEstimate
from simgen.dataset.observation_reader import SceneObservation


class MissingGroundTruthError(RuntimeError):
    """The oracle was asked for estimates but the env's info holds no ground truth."""


class EnvOracleEstimator:
    """``estimate(scene, priors)`` from the latest env ``info["ground_truth"]`` (camera frame:
    ``rotation`` (n, 3, 3) NOCS -> camera, ``translation`` (n, 3) m, ``scale`` (n,) m, ``size``
    (n, 3), ``dense_points`` (n, M, 3) NOCS shape, ``instance_ids`` (n,)), matched to the observed
    instances by id. Score 1."""

    name = "env-oracle"
    seed = 0

    def __init__(self) -> None:
        self.info: dict | None = None

    def update_info(self, info: dict) -> None:
        """Remember the env's latest ``info`` (from ``reset`` or ``step``)."""
        self.info = info

    def _ground_truth(self) -> dict:
        if self.info is None or "ground_truth" not in self.info:
            raise MissingGroundTruthError(
                "EnvOracleEstimator: the env's info has no 'ground_truth'; make the env with ground_truth=True "
                "(e.g. gymnasium.make('simgen/TabletopGrasp-v0', ground_truth=True)) to use the oracle, "
                "or pick a non-oracle estimator ('centroid', 'icp' or a checkpoint)")
        return self.info["ground_truth"]

    def estimate(self, scene: SceneObservation, priors: dict[str, np.ndarray]) -> list[list[InstanceEstimate]]:
        truth = self._ground_truth()
        ids = [int(i) for i in np.asarray(truth["instance_ids"]).reshape(-1)]
        out = []
        for view in scene.views:
            estimates = []
            for iid, category in zip(view.instance_ids, view.categories):
                if int(iid) not in ids:
                    raise KeyError(f"EnvOracleEstimator: observed instance {int(iid)} is not in info['ground_truth']"
                                   f"['instance_ids'] = {ids}")
                j = ids.index(int(iid))
                estimates.append(InstanceEstimate(
                    instance_id=int(iid), category=str(category), rotation=truth["rotation"][j],
                    translation=truth["translation"][j], scale=float(truth["scale"][j]), size=truth["size"][j],
                    shape=truth["dense_points"][j], score=1.0))
            out.append(estimates)
        return out
