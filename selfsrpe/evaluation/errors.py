"""Per-instance pose, size and shape errors (NOCS / SPD conventions). Pure functions.

Frames and units (DESIGN.md): a pose maps the NOCS frame into the camera frame,
``p_cam = s * R @ p_nocs + t`` (``R`` (3, 3), ``t`` (3,) metres, ``s`` the bounding-box diagonal
in metres). Symmetry about the NOCS y axis (bottle, bowl, can; a mug whose handle is not
visible) is a flag that the caller takes from the ground truth
(``InstanceGroundTruth.symmetric_about_y``).

Reference code checked (hughw19/NOCS_CVPR2019 ``utils.py`` and its port mentian/object-deformnet
``lib/utils.py``, the SPD evaluation):

- ``compute_RT_degree_cm_symmetry`` / ``compute_RT_errors``: rotation error
  ``arccos((tr(R1 R2^T) - 1) / 2)``; for y-symmetric objects ``arccos(y1 . y2)`` with ``yi = Ri @ e_y``;
  translation error ``||T1 - T2|| * 100`` (cm). SPD clips the cosine to [-1, 1]. Here the same
  angles are computed with ``atan2(sin, cos)``, which equals the arccos value up to round-off but
  stays exact near 0° (a perfect estimate gives 0, not 1e-6°).
- ``lib/nn_distance`` + ``ChamferLoss`` (SPD): squared nearest-neighbour distances, mean per
  direction, the two directions summed (see :func:`chamfer_distance`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from selfsrpe.geometry.transforms import rotation_angle

def rotation_errors_deg(R_pred: np.ndarray, R_gt: np.ndarray, symmetric_about_y) -> np.ndarray:
    """Pairwise rotation errors in degrees, in [0, 180].

    Args:
        R_pred: (P, 3, 3) predicted NOCS -> camera rotations.
        R_gt: (G, 3, 3) ground-truth rotations.
        symmetric_about_y: (G,) bool (or a scalar bool for all): when set for ground truth j, the
            error is the angle between the rotated y axes ``R_pred @ e_y`` and ``R_gt @ e_y`` (NOCS:
            arccos of y_pred . y_gt), otherwise the geodesic angle of ``R_pred @ R_gt^T``.

    Returns:
        (P, G) float64 degrees.
    """
    Rp = np.asarray(R_pred, dtype=np.float64).reshape(-1, 3, 3)
    Rg = np.asarray(R_gt, dtype=np.float64).reshape(-1, 3, 3)
    sym = np.broadcast_to(np.asarray(symmetric_about_y, dtype=bool), (len(Rg),))
    # Geodesic angle of D = Rp Rg^T: cos = (tr D - 1) / 2, sin = |vee(D - D^T)| / 2.
    D = np.einsum("pik,gjk->pgij", Rp, Rg)
    geodesic = rotation_angle(D)
    # Angle between the y axes (columns 1), normalised as in NOCS.
    yp = Rp[:, :, 1] / np.linalg.norm(Rp[:, :, 1], axis=-1, keepdims=True)
    yg = Rg[:, :, 1] / np.linalg.norm(Rg[:, :, 1], axis=-1, keepdims=True)
    cos_y = yp @ yg.T
    sin_y = np.linalg.norm(np.cross(yp[:, None, :], yg[None, :, :]), axis=-1)
    axis_angle = np.arctan2(sin_y, cos_y)
    return np.degrees(np.where(sym[None, :], axis_angle, geodesic))


def rotation_error_deg(R_pred: np.ndarray, R_gt: np.ndarray, symmetric_about_y: bool) -> float:
    """Rotation error in degrees between two (3, 3) rotations; see :func:`rotation_errors_deg`."""
    return float(rotation_errors_deg(R_pred, R_gt, bool(symmetric_about_y))[0, 0])


def rotation_errors_deg_reference(R_pred: np.ndarray, R_gt: np.ndarray, symmetric_about_y) -> np.ndarray:
    """(P, G) rotation errors in degrees computed as SPD ``compute_RT_errors`` does (nocs protocol).

    ``arccos(clip((tr(R1 @ R2.T) - 1) / 2, -1, 1))``, or for y-symmetric ground truth
    ``arccos(clip(y1 . y2 / (|y1| |y2|), -1, 1))`` with ``yi = Ri @ [0, 1, 0]``, pair by pair in the
    references' operation order. Near 0° and 180° arccos amplifies round-off (a perfect estimate
    gives up to ~1e-6° instead of 0); NOCS's ``compute_RT_degree_cm_symmetry`` does not clip and
    returns NaN there on some builds — this follows SPD, which clips.
    """
    Rp = np.asarray(R_pred, dtype=np.float64).reshape(-1, 3, 3)
    Rg = np.asarray(R_gt, dtype=np.float64).reshape(-1, 3, 3)
    sym = np.broadcast_to(np.asarray(symmetric_about_y, dtype=bool), (len(Rg),))
    y = np.array([0, 1, 0])
    out = np.zeros((len(Rp), len(Rg)))
    for i in range(len(Rp)):
        for j in range(len(Rg)):
            if sym[j]:
                y1, y2 = Rp[i] @ y, Rg[j] @ y
                cos_theta = y1.dot(y2) / (np.linalg.norm(y1) * np.linalg.norm(y2))
            else:
                cos_theta = (np.trace(Rp[i] @ Rg[j].transpose()) - 1) / 2
            out[i, j] = np.arccos(np.clip(cos_theta, -1.0, 1.0)) * 180 / np.pi
    return out


def translation_errors_cm_reference(t_pred: np.ndarray, t_gt: np.ndarray) -> np.ndarray:
    """(P, G) ``np.linalg.norm(T1 - T2) * 100`` pair by pair, as the references (nocs protocol)."""
    tp = np.asarray(t_pred, dtype=np.float64).reshape(-1, 3)
    tg = np.asarray(t_gt, dtype=np.float64).reshape(-1, 3)
    out = np.zeros((len(tp), len(tg)))
    for i in range(len(tp)):
        for j in range(len(tg)):
            out[i, j] = np.linalg.norm(tp[i] - tg[j]) * 100
    return out


def translation_errors_cm(t_pred: np.ndarray, t_gt: np.ndarray) -> np.ndarray:
    """(P, G) pairwise Euclidean distances in centimetres between (P, 3) and (G, 3) metre positions."""
    tp = np.asarray(t_pred, dtype=np.float64).reshape(-1, 3)
    tg = np.asarray(t_gt, dtype=np.float64).reshape(-1, 3)
    return 100.0 * np.linalg.norm(tp[:, None, :] - tg[None, :, :], axis=-1)


def translation_error_cm(t_pred: np.ndarray, t_gt: np.ndarray) -> float:
    """Euclidean distance in centimetres between two (3,) positions given in metres."""
    return float(translation_errors_cm(t_pred, t_gt)[0, 0])


def relative_scale_error(s_pred: float, s_gt: float) -> float:
    """|s_pred - s_gt| / s_gt for bounding-box diagonals (dimensionless; as SPD's compute_sRT_errors)."""
    return float(abs(float(s_pred) - float(s_gt)) / float(s_gt))


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Chamfer distance between two canonical point sets, SPD convention.

    ``mean_i min_j |a_i - b_j|² + mean_j min_i |a_i - b_j|²``: *squared* nearest-neighbour
    distances, averaged within each direction, the two directions summed (SPD ``ChamferLoss``
    with ``nn_distance``, which returns squared distances, and ``backward_weight = 1``).

    Args:
        a: (N, 3) points in the NOCS frame (normalised units: bounding-box diagonal 1).
        b: (M, 3) points in the NOCS frame.

    Returns:
        The distance in squared NOCS-normalised units; shape tables report it × 10³ (i.e. in
        units of 10⁻³).
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    if len(a) == 0 or len(b) == 0:
        raise ValueError(f"chamfer_distance needs non-empty point sets, got {len(a)} and {len(b)} points")
    d_ab, _ = cKDTree(b).query(a)
    d_ba, _ = cKDTree(a).query(b)
    return float(np.mean(d_ab ** 2) + np.mean(d_ba ** 2))
