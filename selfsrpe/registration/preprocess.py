"""Preparation of an observed partial cloud for registration (camera frame, metres): point
spacing, camera-facing normals, along-ray denoising and a robust extent.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def median_spacing(tree: cKDTree, points: np.ndarray) -> float:
    nn, _ = tree.query(points, k=2)
    return float(max(np.median(nn[:, 1]), 1e-9))


def cloud_normals(P: np.ndarray, normals: np.ndarray | None, k: int = 16) -> np.ndarray:
    """(M, 3) unit normals of camera-frame cloud P, facing the camera; invalid ones re-estimated."""
    if normals is not None:
        n = np.array(normals, dtype=np.float64)
        norm = np.linalg.norm(n, axis=1)
        bad = ~np.isfinite(norm) | (norm < 0.5)
    else:
        n = np.zeros_like(P)
        bad = np.ones(len(P), dtype=bool)
    if bad.any():
        _, idx = cKDTree(P).query(P[bad], k=min(k, len(P)))
        nb = P[idx] - P[idx].mean(axis=1, keepdims=True)
        _, _, vt = np.linalg.svd(nb, full_matrices=False)
        n[bad] = vt[:, 2]
        norm = np.linalg.norm(n, axis=1)
    n = n / np.maximum(norm, 1e-12)[:, None]
    n[(n * P).sum(axis=1) > 0] *= -1.0
    return n


def denoise_along_rays(P: np.ndarray, N: np.ndarray, k: int) -> np.ndarray:
    """Move each point along its viewing ray onto the plane (centroid, normal) of its k neighbours.

    One moving-least-squares projection step; the shift is capped at twice the neighbourhood's
    own spread along the normal, so clean clouds barely move and edges are not dragged.
    """
    if k < 3 or len(P) < k:
        return P
    _, idx = cKDTree(P).query(P, k=k)
    nb = P[idx]
    c = nb.mean(axis=1)
    ray = P / np.maximum(np.linalg.norm(P, axis=1, keepdims=True), 1e-9)
    off = ((P - c) * N).sum(axis=1)
    dn = (ray * N).sum(axis=1)
    dn = np.where(np.abs(dn) < 0.3, np.where(dn < 0, -0.3, 0.3), dn)  # grazing rays: bounded step
    spread = np.sqrt((((nb - c[:, None]) * N[:, None]) ** 2).sum(axis=2).mean(axis=1))
    step = np.clip(-off / dn, -2.0 * spread - 1e-5, 2.0 * spread + 1e-5)
    return P + step[:, None] * ray


def robust_extent(points: np.ndarray) -> float:
    """Diagonal (metres) of the principal-axis box of the central 96 % of the cloud per axis."""
    centred = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    lo, hi = np.percentile(centred @ vt.T, [2.0, 98.0], axis=0)
    return float(max(np.linalg.norm(hi - lo), 1e-4))
