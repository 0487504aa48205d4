"""The LEGACY NOCS 3D IoU — wrong by design; only for comparison with published tables.

Reproduces hughw19/NOCS_CVPR2019 ``utils.py`` ``compute_3d_iou_new`` (identical in SPD's
``lib/utils.py`` ``compute_3d_IoU``), bug included: see :func:`iou_3d_legacy_nocs`. The IoU that
selfsrpe reports is the exact one, ``selfsrpe.evaluation.box_iou``.
"""

from __future__ import annotations

import numpy as np

from selfsrpe.evaluation.boxes import NOCS_CORNER_SIGNS, BoxPose, all_pairs, as_box_arrays
from selfsrpe.geometry.transforms import rotation_about_y

#: Rotations of the legacy NOCS symmetric loop: 2*pi*i/20, i = 0..19 (``compute_3d_iou_new``).
LEGACY_NOCS_ROTATIONS = 20


def _legacy_nocs_asymmetric_ious(corners_1: np.ndarray, corners_2: np.ndarray) -> np.ndarray:
    """NOCS ``asymmetric_3d_iou`` on (..., 3, 8) corner arrays, bug included; returns (...).

    ``np.amax(bbox, axis=0)`` on a (3, 8) array reduces over x, y, z, giving one number per
    *corner*; the "box" is then the 8-dimensional interval [min_k, max_k] over corners k:
    ``inter = prod(min(max1, max2) - max(min1, min2))`` (0 if any factor < 0),
    ``union = prod(max1 - min1) + prod(max2 - min2) - inter``.
    """
    max_1, min_1 = corners_1.max(axis=-2), corners_1.min(axis=-2)
    max_2, min_2 = corners_2.max(axis=-2), corners_2.min(axis=-2)
    overlap = np.minimum(max_1, max_2) - np.maximum(min_1, min_2)
    inter = np.where(overlap.min(axis=-1) < 0, 0.0, np.prod(overlap, axis=-1))
    union = np.prod(max_1 - min_1, axis=-1) + np.prod(max_2 - min_2, axis=-1) - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        # NOCS would divide by zero (nan) on a zero union; that needs a corner with x = y = z.
        return np.where(union > 0, inter / union, 0.0)


def iou_3d_legacy_nocs_pairs(preds, gts, symmetric_about_y, n_rotations: int = LEGACY_NOCS_ROTATIONS) -> np.ndarray:
    """(N,) LEGACY NOCS 3D IoUs of N aligned pairs; see :func:`iou_3d_legacy_nocs`. Arguments as
    :func:`iou_3d_pairs`."""
    p, g = as_box_arrays(preds), as_box_arrays(gts)
    if len(p) != len(g):
        raise ValueError(f"iou_3d_legacy_nocs_pairs needs as many predictions as ground truths, "
                         f"got {len(p)} and {len(g)}")
    sym = np.broadcast_to(np.asarray(symmetric_about_y, dtype=bool), (len(p),))
    turns = rotation_about_y(2 * np.pi * np.arange(n_rotations) / float(n_rotations))  # i = 0 first
    out = np.zeros(len(p))
    for start in range(0, len(p), 4096):
        k = slice(start, start + 4096)
        local_p = NOCS_CORNER_SIGNS[None] * p.size[k, None, :] / 2  # (n, 8, 3): get_3d_bbox(scales)
        local_g = NOCS_CORNER_SIGNS[None] * g.size[k, None, :] / 2
        sR_p = p.scale[k, None, None, None] * np.matmul(p.rotation[k, None], turns[None])  # sRT_pred @ Ry
        corners_p = np.einsum("pnij,pcj->pnic", sR_p, local_p) + p.translation[k, None, :, None]  # (n, T, 3, 8)
        sR_g = g.scale[k, None, None] * g.rotation[k]
        corners_g = np.einsum("pij,pcj->pic", sR_g, local_g) + g.translation[k, :, None]  # (n, 3, 8)
        ious = _legacy_nocs_asymmetric_ious(corners_p, corners_g[:, None])  # (n, T)
        out[k] = np.where(sym[k], np.maximum(0.0, ious.max(axis=1)), ious[:, 0])
    return out


def iou_3d_legacy_nocs_matrix(preds, gts, symmetric_about_y, n_rotations: int = LEGACY_NOCS_ROTATIONS) -> np.ndarray:
    """(P, G) LEGACY NOCS 3D IoUs of every prediction against every ground truth."""
    p, g = as_box_arrays(preds), as_box_arrays(gts)
    i, j = all_pairs(len(p), len(g))
    sym = np.broadcast_to(np.asarray(symmetric_about_y, dtype=bool), (len(g),))
    return iou_3d_legacy_nocs_pairs(p.take(i), g.take(j), sym[j], n_rotations).reshape(len(p), len(g))


def iou_3d_legacy_nocs(pred: BoxPose, gt: BoxPose, symmetric_about_y: bool,
                       n_rotations: int = LEGACY_NOCS_ROTATIONS) -> float:
    """LEGACY NOCS 3D IoU — wrong by design; only for comparison with published tables.

    Reproduces hughw19/NOCS_CVPR2019 ``utils.py`` ``compute_3d_iou_new`` (identical in SPD's
    ``lib/utils.py`` ``compute_3d_IoU``), called there as ``(pred_RT, gt_RT, pred_scales, gt_scales)``:

    - ``get_3d_bbox(scales)`` builds the (3, 8) corners at ``±scales/2`` in NOCS-corner order
      (:data:`NOCS_CORNER_SIGNS`), ``scales`` being the NOCS-frame extents (our ``size``), and
      ``transform_coordinates_3d`` applies the 4x4 ``sRT = [[s R, t], [0, 1]]``: the corners are
      those of our metric box ``s * size``.
    - ``asymmetric_3d_iou`` takes ``np.amax/np.amin(bbox, axis=0)`` — over x, y, z instead of over
      corners — and multiplies the 8 per-corner ranges (:func:`_legacy_nocs_asymmetric_ious`). The
      value depends on the absolute camera-frame position; it is not a box IoU.
    - Symmetric ground truth (bottle, bowl, can; mug with handle not visible): ``max_iou = 0``, then
      for i = 0..n-1, n = 20, ``max_iou = max(max_iou, asym(sRT_pred @ Ry(2 pi i / n), sRT_gt))`` —
      the predicted box turned about its own y axis.
    """
    return float(iou_3d_legacy_nocs_pairs([pred], [gt], bool(symmetric_about_y), n_rotations)[0])
