"""The oracle: returns the ground truth. It exists to validate the evaluator (which must score
it perfect) and is the one estimator that reads ground truth; never use it for training."""

from __future__ import annotations

import numpy as np

from selfsrpe.estimators.base import InstanceEstimate
from simgen.dataset.ground_truth_reader import GroundTruthReader
from simgen.dataset.observation_reader import SceneObservation


class OracleEstimator:
    name = "oracle"

    def __init__(self, ground_truth: GroundTruthReader):
        self.ground_truth = ground_truth

    def estimate(self, scene: SceneObservation, priors: dict[str, np.ndarray]) -> list[list[InstanceEstimate]]:
        out = []
        for v, view in enumerate(scene.views):
            truth = {g.instance_id: g for g in self.ground_truth.view(scene.index, v)}
            estimates = []
            for iid in view.instance_ids:
                g = truth[int(iid)]
                estimates.append(
                    InstanceEstimate(
                        instance_id=g.instance_id, category=g.category, rotation=g.rotation, translation=g.translation,
                        scale=g.scale, size=g.size, shape=self.ground_truth.asset(g.asset_id).dense_points, score=1.0,
                    )
                )
            out.append(estimates)
        return out
