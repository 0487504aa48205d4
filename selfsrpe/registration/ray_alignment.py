"""Depth alignment along the viewing rays: the offset that centres a depth cloud's noise on a posed surface.

Why. A depth camera's noise runs along the viewing rays, and on the kinect model of simgen it is
large (multiplicative gamma with shape 1000: 3 % of the depth, about 3 cm at 1 m, per pixel), so
the observed partial cloud is a shell several centimetres thick around the visible surface.
Nearest-neighbour fits (Chamfer, ICP, the network's pose score) are not centred in such a shell
on a convex object: a point in front of the surface is as far from it as its offset, a point
behind it is often nearer to the surface's sides than to its front, so the fit prefers the
surface a little in front of the truth. On the held-out tabletop scenes the network, ICP and even
the pose score at the true pose and true shape put the object centre 0.4-1.2 cm too near the
camera (median per category), which costs more IoU than any rotation error on thin objects.

What. For every observed point p (ray direction d = p / |p|), intersect its ray with the tangent
plane of the posed surface point whose direction from the camera is nearest to d, among the
points that face the camera; the residual is |p| minus that depth. The noise is symmetric along
the ray, so the median residual estimates how far the surface must move along the rays for the
cloud to straddle it. Only the translation moves, along the ray through the object's centre.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def along_ray_offset(points: np.ndarray, surface: np.ndarray, normals: np.ndarray, facing: float = 0.2,
                     window: float = 0.08, min_facing: int = 10) -> float | None:
    """Median signed distance (metres) along the viewing rays from a posed surface to the observed points.

    Args:
        points: (N, 3) observed points, camera frame (camera at the origin), metres.
        surface: (M, 3) posed surface points, same frame; normals: (M, 3) their outward unit normals.
        facing: a surface point takes part when n . (-direction to it) exceeds this (faces the camera).
        window: residuals beyond +-window metres (mask bleeding onto the background, a neighbour)
            are left out.
        min_facing: fewer facing surface points (or kept residuals) than this gives None.
    Returns:
        The median residual: positive when the cloud lies behind the surface (move the surface away
        from the camera by this much), or None when it is undefined.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    surface = np.asarray(surface, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(surface.shape)
    depth_s = np.linalg.norm(surface, axis=1)
    depth_p = np.linalg.norm(points, axis=1)
    ok_p = depth_p > 1e-9
    points, depth_p = points[ok_p], depth_p[ok_p]
    dir_s = surface / np.maximum(depth_s, 1e-9)[:, None]
    front = (normals * -dir_s).sum(axis=1) > facing
    if front.sum() < min_facing or len(points) < min_facing:
        return None
    q, n = surface[front], normals[front]
    dir_p = points / depth_p[:, None]
    _, j = cKDTree(dir_s[front]).query(dir_p)
    cos = (dir_p * n[j]).sum(axis=1)  # < 0 for a facing plane; bounded away from grazing
    cos = np.where(np.abs(cos) < facing, np.where(cos < 0, -facing, facing), cos)
    residual = depth_p - (q[j] * n[j]).sum(axis=1) / cos
    residual = residual[np.abs(residual) < window]
    if len(residual) < min_facing:
        return None
    return float(np.median(residual))


def shift_along_ray(translation: np.ndarray, offset: float) -> np.ndarray:
    """(3,) ``translation`` moved by ``offset`` metres along the camera ray through it (away if > 0)."""
    t = np.asarray(translation, dtype=np.float64).reshape(3)
    return t + offset * t / max(float(np.linalg.norm(t)), 1e-9)
