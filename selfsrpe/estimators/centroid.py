"""The floor: the category prior at the cloud's centroid, identity rotation, scale from extent."""

from __future__ import annotations

import numpy as np

from selfsrpe.estimators.base import InstanceEstimate, PerViewEstimator


class CentroidEstimator(PerViewEstimator):
    """No registration at all: what any method must beat.

    rotation = identity (NOCS axes = camera axes), translation = centroid of the partial cloud,
    scale = diagonal of the cloud's axis-aligned bounding box, size and shape = the prior's.
    Deterministic: ``rng`` is accepted for the contract and unused.
    """

    name = "centroid"

    def estimate_instance(self, points, normals, category, instance_id, priors, *, rng=None) -> InstanceEstimate:
        prior = priors[category]
        extent = points.max(axis=0) - points.min(axis=0)
        return InstanceEstimate(
            instance_id=instance_id, category=category, rotation=np.eye(3), translation=points.mean(axis=0),
            scale=float(np.linalg.norm(extent)), size=prior.max(axis=0) - prior.min(axis=0), shape=prior, score=1.0,
        )
