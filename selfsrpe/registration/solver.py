"""Similarity registration kernels: closed-form fit, damped Gauss-Newton step, robust weights,
surface distances and convergence. Batched over H hypotheses as (H, M, 3) numpy arrays; camera
frame, metres. Pure functions of their inputs.
"""

from __future__ import annotations

import numpy as np

from selfsrpe.geometry.transforms import rotation_angle, rotation_vector_to_matrix, skew


def surface_distance(e: np.ndarray, n: np.ndarray, radius) -> tuple[np.ndarray, np.ndarray]:
    """Surface distance of offsets e (..., 3) at unit normals n: normal part, plus the tangential
    part beyond ``radius`` (the sampling spacing, broadcastable to e[..., 0]).

    Returns the distance and the tangential excess (both (...,))."""
    en = (e * n).sum(-1)
    et = np.sqrt(np.maximum((e * e).sum(-1) - en * en, 0.0))
    excess = np.maximum(et - radius, 0.0)
    return np.sqrt(en * en + excess * excess), excess


def trim_weights(dist: np.ndarray, valid: np.ndarray, fraction: float) -> np.ndarray:
    """(H, M) 0/1 weights keeping, per row, the ``fraction`` closest valid correspondences."""
    if fraction >= 1.0:
        return valid.astype(np.float64)
    d = np.where(valid, dist, np.inf)
    count = np.clip((valid.sum(axis=1) * fraction).astype(int), 1, d.shape[1])
    thresh = np.take_along_axis(np.sort(d, axis=1), (count - 1)[:, None], axis=1)
    return (valid & (d <= thresh)).astype(np.float64)


def umeyama(src: np.ndarray, dst: np.ndarray, w: np.ndarray):
    """Batched weighted similarity fit ``dst ~ s R src + t`` (closed form).

    Args:
        src, dst: (H, M, 3) corresponding points; w: (H, M) non-negative weights.

    Returns:
        R (H, 3, 3), s (H,), and the weighted means of src and dst (H, 3) (t = mu_d - s R mu_s).
    """
    wn = w / np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
    mu_s = np.einsum("hm,hmi->hi", wn, src)
    mu_d = np.einsum("hm,hmi->hi", wn, dst)
    xs = src - mu_s[:, None]
    xd = dst - mu_d[:, None]
    cov = np.matmul(np.swapaxes(xd * wn[..., None], 1, 2), xs)
    U, S, Vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    d[d == 0] = 1.0
    D = np.ones((len(w), 3))
    D[:, 2] = d
    R = np.matmul(U * D[:, None, :], Vt)
    var_s = np.einsum("hm,hmi,hmi->h", wn, xs, xs)
    return R, (S * D).sum(axis=1) / np.maximum(var_s, 1e-12), mu_s, mu_d


def plane_step(x, p, n, w_plane, w_point, max_angle: float = 0.35, lock_rotation: bool = False):
    """One damped Gauss-Newton similarity step for batched correspondences (camera frame).

    Minimises sum w_plane (n.(x' - p))^2 + w_point |x' - p|^2 over
    x' = (1 + ds) exp([dw]x) (x - c) + c + dt, c the weighted centroid of x.

    Args:
        x: (H, M, 3) current model points; p: (H, M, 3) their targets; n: (H, M, 3) unit normals
            at the targets; w_plane, w_point: (H, M) weights.

    Returns:
        dR (H, 3, 3), the scale factor 1 + ds (H,), the centre c (H, 3) and dt (H, 3).
        ``lock_rotation``: solve for ds and dt only (dR is the identity).
    """
    wsum = np.maximum((w_plane + w_point).sum(axis=1, keepdims=True), 1e-12)
    c = ((w_plane + w_point)[..., None] * x).sum(axis=1) / wsum
    a = x - c[:, None]
    e = x - p
    J = np.concatenate([np.cross(a, n), n, (n * a).sum(-1, keepdims=True)], axis=-1)  # (H, M, 7)
    Jw = J * w_plane[..., None]
    A = np.matmul(np.swapaxes(Jw, 1, 2), J)
    b = np.einsum("hmi,hm->hi", Jw, (n * e).sum(-1))
    # Point rows J = [-[a]x, I, a], summed in closed form: sum w [a]x^T [a]x = sum w (|a|^2 I - a a^T),
    # sum w [a]x = [sum w a]x, and [a]x^T a = 0.
    wq = w_point[..., None]
    wa = (wq * a).sum(1)
    waa = (w_point * (a * a).sum(-1)).sum(1)
    Swa = skew(wa)
    A[:, :3, :3] += waa[:, None, None] * np.eye(3) - np.matmul(np.swapaxes(wq * a, 1, 2), a)
    A[:, :3, 3:6] += Swa
    A[:, 3:6, :3] -= Swa
    A[:, 3:6, 3:6] += w_point.sum(1)[:, None, None] * np.eye(3)
    A[:, 6, 6] += waa
    A[:, 3:6, 6] += wa
    A[:, 6, 3:6] += wa
    b[:, :3] += (wq * np.cross(a, e)).sum(1)
    b[:, 3:6] += (wq * e).sum(1)
    b[:, 6] += (w_point * (a * e).sum(-1)).sum(1)
    damp = (1e-6 * np.trace(A, axis1=1, axis2=2) + 1e-12)[:, None, None] * np.eye(7)
    if lock_rotation:
        delta = np.zeros_like(b)
        delta[:, 3:] = -np.linalg.solve((A + damp)[:, 3:, 3:], b[:, 3:, None])[..., 0]
    else:
        delta = -np.linalg.solve(A + damp, b[..., None])[..., 0]
    dw = delta[:, :3]
    dw = dw * np.minimum(1.0, max_angle / np.maximum(np.linalg.norm(dw, axis=1), 1e-12))[:, None]
    return rotation_vector_to_matrix(dw), 1.0 + np.clip(delta[:, 6], -0.3, 0.3), c, delta[:, 3:6]


def converged(R, s, t, R_new, s_new, t_new, angle: float = 2e-4, rel: float = 2e-4) -> bool:
    """Whether every hypothesis moved less than ``angle`` radians and ``rel`` times its scale."""
    moved_angle = rotation_angle(np.matmul(np.swapaxes(R, 1, 2), R_new))
    moved = np.maximum(np.linalg.norm(t_new - t, axis=1), np.abs(s_new - s)) / s
    return bool(np.all(moved_angle < angle) and np.all(moved < rel))
