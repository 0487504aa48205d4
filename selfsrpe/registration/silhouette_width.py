"""Silhouette width: an upright, rotationally symmetric object's diameter from its observed outline.

The kinect-like depth noise moves each point along its own viewing ray (``ray_alignment``), so the
cloud's extent along the rays is blurred by centimetres while its extent across them — where the
object's outline falls in the image — is exact up to a pixel. A fit of the category prior takes
the prior's proportions with it: on the validation set ``data/val2_tabletop`` the posed prior of a
bottle was a median 14 % too narrow for its height, a can's 11 % too wide.

``fit_silhouette_width`` measures the outline across the view: every observed point and every point
of the posed shape is moved along its ray onto the plane through the estimated centre that faces
the camera (which removes the depth, and the depth noise, and keeps the pixel), and both are
projected on the horizontal direction across the view. The ratio of the two spreads (between the
``percentile`` and ``100 - percentile`` percentiles, the same statistic on both, so that its bias
cancels) rescales the two horizontal NOCS axes x and z of a shape that is symmetric about its y
axis, standing within ``max_tilt_deg`` of upright; the ratio is clipped to ``bounds``. Height,
rotation and translation stay. An occluder that hides one side of the outline makes the object
look narrower; ``bounds`` limits what that can cost.
"""

from __future__ import annotations

import numpy as np

from selfsrpe.estimators.base import InstanceEstimate
from selfsrpe.registration.table_contact import stretch_estimate, upright_axis


def across_view(points: np.ndarray, centre: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """(N,) coordinates along ``direction`` of camera-frame ``points`` (N, 3) moved along their rays
    onto the plane through ``centre`` (3,) whose normal is the ray through ``centre``."""
    normal = centre / np.linalg.norm(centre)
    depth = points @ normal
    on_plane = points * ((centre @ normal) / np.where(np.abs(depth) > 1e-9, depth, 1e-9))[:, None]
    return (on_plane - centre) @ direction


def silhouette_width_ratio(estimate: InstanceEstimate, points: np.ndarray, camera_to_world: np.ndarray,
                           percentile: float = 1.0, max_tilt_deg: float = 25.0) -> float | None:
    """Observed over posed width across the view (module docstring), or None when undefined.

    Args:
        estimate: the pose (camera frame) and the NOCS shape (``posed_shape`` when set).
        points: (N, 3) the instance's observed camera-frame cloud.
        camera_to_world: (4, 4); the world has z up.

    Returns None when the estimate's NOCS y axis is not within ``max_tilt_deg`` of upright, or
    fewer than 20 points are observed.
    """
    c2w = np.asarray(camera_to_world, np.float64)
    axis, cos_tilt = upright_axis(estimate.rotation, c2w)
    points = np.asarray(points, np.float64)
    if axis != 1 or cos_tilt < np.cos(np.radians(max_tilt_deg)) or len(points) < 20:
        return None
    centre = np.asarray(estimate.translation, np.float64)
    across = np.cross(c2w[2, :3], centre)  # horizontal and across the ray through the centre
    norm = float(np.linalg.norm(across))
    if norm < 1e-9:
        return None  # looking straight down: every horizontal direction is across the view
    across /= norm
    posed = estimate.scale * np.asarray(estimate.box_shape, np.float64) @ estimate.rotation.T + centre
    low, high = percentile, 100.0 - percentile
    observed = np.percentile(across_view(points, centre, across), [low, high])
    model = np.percentile(across_view(posed, centre, across), [low, high])
    spread = float(model[1] - model[0])
    return None if spread <= 1e-9 else float(observed[1] - observed[0]) / spread


def fit_silhouette_width(estimate: InstanceEstimate, points: np.ndarray, camera_to_world: np.ndarray,
                         percentile: float = 1.0, bounds: tuple[float, float] = (0.8, 1.25),
                         max_tilt_deg: float = 25.0) -> InstanceEstimate:
    """``estimate`` with its NOCS x and z axes scaled by the clipped width ratio; itself when undefined."""
    ratio = silhouette_width_ratio(estimate, points, camera_to_world, percentile, max_tilt_deg)
    if ratio is None:
        return estimate
    factor = float(np.clip(ratio, *bounds))
    return stretch_estimate(estimate, np.array([factor, 1.0, factor]), estimate.translation)
