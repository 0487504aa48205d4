"""The env oracle: estimates that are the simulator's ground truth, for upper-bound grasping runs.

It reads ``info["ground_truth"]``, which a ``simgen.envs`` env returns only when it was made with
``ground_truth=True``; ``EstimatorWrapper`` hands it every reset's and step's ``info`` through
``update_info`` before asking for estimates. Ground truth is labelled oracle knowledge (DESIGN.md,
the self-supervision boundary): never train on it.

``shape_source="prior"`` (the benchmark's ``oracle_prior``) keeps the true pose and scale but
reports the category prior as the shape and its box as the size: what the shipped network plans
on (it poses the prior), so the gap between ``oracle`` and ``oracle_prior`` is what the shape
costs a grasp planner, and the gap between ``oracle_prior`` and the network what its pose costs.
``shape_source="prior_box"`` (``oracle_prior_box``) stretches the prior along each NOCS axis to
the instance's true box: what is left of the shape's cost once the box is right is the finer
shape's (a lid's angle, a lens).
"""

from __future__ import annotations

import numpy as np

from selfsrpe.estimators.base import InstanceEstimate
from simgen.dataset.observation_reader import SceneObservation


#: ``EnvOracleEstimator`` shapes: the instance's own points, its category's prior, or that prior
#: stretched along each NOCS axis to the instance's true box.
SHAPE_SOURCES = ("truth", "prior", "prior_box")


class MissingGroundTruthError(RuntimeError):
    """The oracle was asked for estimates but the env's info holds no ground truth."""


class EnvOracleEstimator:
    """``estimate(scene, priors)`` from the latest env ``info["ground_truth"]`` (camera frame:
    ``rotation`` (n, 3, 3) NOCS -> camera, ``translation`` (n, 3) m, ``scale`` (n,) m, ``size``
    (n, 3), ``dense_points`` (n, M, 3) NOCS shape, ``instance_ids`` (n,)), matched to the observed
    instances by id. Score 1. With ``shape_source="prior"``, the shape is ``priors[category]``
    and the size its box extents over their norm (the pose and scale stay the truth's); with
    ``"prior_box"``, that prior stretched per axis by the true shape's extents over the prior's,
    about its box centre moved to the true box's centre, and the true size."""

    name = "env-oracle"
    seed = 0

    def __init__(self, shape_source: str = "truth") -> None:
        if shape_source not in SHAPE_SOURCES:
            raise ValueError(f"EnvOracleEstimator: shape_source {shape_source!r}; accepted: {', '.join(SHAPE_SOURCES)}")
        self.shape_source = shape_source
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
                shape, size = truth["dense_points"][j], truth["size"][j]
                if self.shape_source != "truth":
                    prior = np.asarray(priors[str(category)], dtype=np.float64)
                    low, high = prior.min(axis=0), prior.max(axis=0)
                    if self.shape_source == "prior":
                        shape, size = prior, (high - low) / max(float(np.linalg.norm(high - low)), 1e-9)
                    else:
                        dense = np.asarray(truth["dense_points"][j], dtype=np.float64)
                        true_low, true_high = dense.min(axis=0), dense.max(axis=0)
                        stretch = (true_high - true_low) / np.maximum(high - low, 1e-9)
                        shape = (prior - (low + high) / 2) * stretch + (true_low + true_high) / 2
                estimates.append(InstanceEstimate(
                    instance_id=int(iid), category=str(category), rotation=truth["rotation"][j],
                    translation=truth["translation"][j], scale=float(truth["scale"][j]), size=size,
                    shape=shape, score=1.0))
            out.append(estimates)
        return out
