"""Rotations, in one place: every selfsrpe module builds and measures rotations with these.

Conventions: right-handed rotation matrices acting on column vectors (``p' = R @ p``), angles in
radians, float64 for the numpy functions. Batched inputs broadcast over leading axes ``...``.
``quaternion_to_matrix`` is the torch function the network's pose head uses (differentiable).
"""

from __future__ import annotations

import numpy as np
import torch


def skew(vectors: np.ndarray) -> np.ndarray:
    """(..., 3, 3) cross-product matrices [v]x of (..., 3) vectors: ``[v]x @ u == cross(v, u)``."""
    v = np.asarray(vectors, dtype=np.float64)
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1), np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def skew_torch(vectors: torch.Tensor) -> torch.Tensor:
    """``skew`` for torch tensors (differentiable): (..., 3) -> (..., 3, 3)."""
    x, y, z = vectors.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([torch.stack([o, -z, y], -1), torch.stack([z, o, -x], -1), torch.stack([-y, x, o], -1)], -2)


def _rodrigues(unit_axes: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(..., 3, 3) ``I + sin(a) K + (1 - cos(a)) K^2`` with K = [axis]x, for unit (..., 3) axes."""
    K = skew(unit_axes)
    return np.eye(3) + np.sin(angles)[..., None, None] * K + (1.0 - np.cos(angles))[..., None, None] * np.matmul(K, K)


def axis_angle_to_matrix(axis: np.ndarray, angle) -> np.ndarray:
    """(..., 3, 3) rotations by ``angle`` (...,) radians about ``axis`` (..., 3), any non-zero
    length (normalised here), right-handed (Rodrigues' formula)."""
    a = np.asarray(axis, dtype=np.float64)
    # One axis: the vector norm (a dot product), which the icosahedral group was always built
    # with; the batched norm sums squares instead and can differ in the last bit.
    norm = np.linalg.norm(a) if a.ndim == 1 else np.linalg.norm(a, axis=-1, keepdims=True)
    if np.any(norm == 0):
        raise ValueError("axis_angle_to_matrix: an axis has zero length")
    return _rodrigues(a / norm, np.asarray(angle, dtype=np.float64))


def rotation_vector_to_matrix(rotation_vectors: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations exp([w]x) of (..., 3) rotation vectors w (axis times angle, radians);
    a zero vector gives the identity."""
    w = np.asarray(rotation_vectors, dtype=np.float64)
    theta = np.linalg.norm(w, axis=-1)
    return _rodrigues(w / np.maximum(theta, 1e-12)[..., None], theta)


def rotation_about_y(angle) -> np.ndarray:
    """(..., 3, 3) rotations by ``angle`` (scalar or (...,)) radians about the y axis (the NOCS up
    axis): ``[[c, 0, s], [0, 1, 0], [-s, 0, c]]`` (NOCS ``y_rotation_matrix``)."""
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 2], out[..., 1, 1], out[..., 2, 0], out[..., 2, 2] = c, s, 1.0, -s, c
    return out


#: (4, 3, 3) the identity and the half turns about x, y and z: the rotations that map an axis-aligned
#: box onto itself (NOCS frame), so a pose and its flips fit a box-like partial view alike.
HALF_TURNS = np.stack([np.diag([1.0, 1.0, 1.0]), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
                       np.diag([-1.0, -1.0, 1.0])])


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle in [0, pi] radians of (..., 3, 3) rotation matrices.

    atan2 of the sine (from the skew part) and the cosine (from the trace): accurate near 0 and
    near pi, where the plain arccos of the trace loses digits.
    """
    R = np.asarray(R, dtype=np.float64)
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    skew_part = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    sin = np.linalg.norm(skew_part, axis=-1) / 2.0
    return np.arctan2(sin, cos)


def quaternion_to_matrix(q: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """(..., 4) quaternions (w, x, y, z), any norm -> (..., 3, 3) rotation matrices (torch).

    q is normalised first (norm clamped at ``eps``) so an unconstrained network output is a valid
    rotation; q and -q give the same matrix.
    """
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(eps)
    w, x, y, z = q.unbind(-1)
    rows = [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))
