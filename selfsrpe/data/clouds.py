"""Point-cloud hygiene shared by every estimator and the trainer.

simgen draws each partial cloud's N0 points from the instance's visible pixels *with
replacement* when there are fewer pixels than N0, so a small or occluded instance repeats points.
A repeat carries no information but weighs its point twice in anything averaged over the cloud:
the centroid and RMS radius that normalise it for the network, ICP's correspondences, farthest-
point subsets. Every consumer therefore counts each point once, through this one function.
"""

from __future__ import annotations

import numpy as np


def distinct_point_indices(points: np.ndarray) -> np.ndarray:
    """(K,) int64 indices into (N, 3) ``points`` of its finite rows, each distinct row once.

    The first occurrence of each distinct row is kept; the indices come in the lexicographic
    order of the rows (``numpy.unique``), so the result does not depend on the order in which the
    points were stored. Normals, colours or any per-point data are taken with the same indices.
    """
    P = np.asarray(points)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"distinct_point_indices: expected (N, 3) points, got shape {P.shape}")
    finite = np.flatnonzero(np.isfinite(P).all(axis=1))
    _, first = np.unique(P[finite], axis=0, return_index=True)
    return finite[first]
