"""Which prior points a camera sees: outward normals of a prior point set (oriented by
visibility votes), self-occlusion by back-face culling and a point z-buffer, occlusion by the
observed depth image, and whether a cloud reaches the image border. Camera frame: OpenCV, metres.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree


@dataclasses.dataclass
class DepthContext:
    """What ``estimate_view`` adds to a cloud: the view's z-depth image (H, W) and K (3, 3)."""

    depth: np.ndarray
    K: np.ndarray


def fibonacci_sphere(count: int) -> np.ndarray:
    """(count, 3) nearly uniform unit directions."""
    i = np.arange(count) + 0.5
    z = 1.0 - 2.0 * i / count
    phi = np.pi * (1.0 + 5.0**0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def prior_normals(prior: np.ndarray, tree: cKDTree, spacing: float, k: int = 12, directions: int = 128) -> np.ndarray:
    """(N, 3) outward unit normals of a prior point set (no mesh at hand).

    Directions from a PCA of the k nearest neighbours; orientation by votes: seen from many
    directions (orthographic z-buffers), a point that is front-most faces the viewer. That is
    what keeps thin parts (a laptop lid, a mug wall) apart, where neighbourhood propagation
    would mix the two faces. Points never front-most point away from the centroid.
    """
    _, idx = tree.query(prior, k=min(k, len(prior)))
    nb = prior[idx] - prior[idx].mean(axis=1, keepdims=True)
    _, _, vt = np.linalg.svd(nb, full_matrices=False)
    n = vt[:, 2]
    votes = np.zeros(len(prior))
    cell = 2.0 * spacing
    for d in fibonacci_sphere(directions):
        a = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(d, a)
        depth = prior @ d  # a viewer looking along +d sees small depths first
        iu = np.floor((prior @ a) / cell).astype(np.int64)
        iv = np.floor((prior @ b) / cell).astype(np.int64)
        key = (iu - iu.min()) * (iv.max() - iv.min() + 1) + (iv - iv.min())
        zmin = np.full(int(key.max()) + 1, np.inf)
        np.minimum.at(zmin, key, depth)
        front = depth <= zmin[key] + 0.5 * spacing
        nd = n[front] @ d
        votes[front] -= nd  # facing the viewer means n . d < 0
    outward = ((prior - prior.mean(axis=0)) * n).sum(axis=1)
    sign = np.where(votes != 0, np.sign(votes), np.where(outward < 0, -1.0, 1.0))
    return n * sign[:, None]


def visible_points(X: np.ndarray, R: np.ndarray, s: np.ndarray, normals: np.ndarray, spacing: float,
                   cell_spacings: float, tolerance_cells: float) -> np.ndarray:
    """(H, N) bool: prior points X (H, N, 3, camera frame) not hidden by the prior itself.

    ``normals`` (N, 3): the prior's outward normals (NOCS frame), turned by the hypotheses' R
    (H, 3, 3); ``s`` (H,) their scales; ``spacing`` the prior's point spacing (NOCS units).
    Back-face culling with the outward normals (which alone settles thin parts), then a z-buffer
    over perspective-projected points with cells of ``cell_spacings`` point spacings at the
    object's depth: a point is visible within ``tolerance_cells`` cells of its cell's nearest
    front-facing point.
    """
    H = len(X)
    facing = (np.matmul(normals, np.swapaxes(R, 1, 2)) * X).sum(-1) < 0
    cell = cell_spacings * spacing * s  # (H,) metres
    z = np.maximum(X[..., 2], 1e-3)
    cs = (cell / np.median(z, axis=1))[:, None]  # in normalised image units
    u = X[..., 0] / z
    v = X[..., 1] / z
    iu = np.minimum(np.floor((u - u.min(axis=1, keepdims=True)) / cs).astype(np.int64), 255)
    iv = np.minimum(np.floor((v - v.min(axis=1, keepdims=True)) / cs).astype(np.int64), 255)
    gu, gv = int(iu.max()) + 1, int(iv.max()) + 1
    key = (np.arange(H)[:, None] * gv + iv) * gu + iu
    zmin = np.full(H * gu * gv, np.inf)
    np.minimum.at(zmin, key[facing], z[facing])
    return facing & (z <= zmin[key] + tolerance_cells * cell[:, None])


def touches_border(P: np.ndarray, ctx: DepthContext, margin: float = 3.0) -> bool:
    """Whether the (M, 3) cloud reaches the image border within ``margin`` pixels (the object may
    continue out of view)."""
    h, w = ctx.depth.shape
    z = np.maximum(P[:, 2], 1e-3)
    u = P[:, 0] / z * ctx.K[0, 0] + ctx.K[0, 2]
    v = P[:, 1] / z * ctx.K[1, 1] + ctx.K[1, 2]
    return bool(u.min() < margin or v.min() < margin or u.max() > w - 1 - margin or v.max() > h - 1 - margin)


def occluded_points(X: np.ndarray, ctx: DepthContext | None, margin: float) -> np.ndarray:
    """(H, N) bool: points X (H, N, 3) that cannot be judged (outside the image, no return) or that
    lie more than ``margin`` metres behind the observed depth at their pixel; all False without
    the depth image."""
    if ctx is None:
        return np.zeros(X.shape[:2], dtype=bool)
    z = np.maximum(X[..., 2], 1e-3)
    h, w = ctx.depth.shape
    col = np.rint(X[..., 0] / z * ctx.K[0, 0] + ctx.K[0, 2]).astype(np.int64)
    row = np.rint(X[..., 1] / z * ctx.K[1, 1] + ctx.K[1, 2]).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    d = ctx.depth[np.clip(row, 0, h - 1), np.clip(col, 0, w - 1)]
    return ~inside | (d <= 0) | (d < z - margin)
