"""Pose and shape errors of selfsrpe.evaluation.errors against hand-derived angles and distances.

Complements test_metrics.py (single pairs of the corrected functions): the pairwise (P, G)
forms, the SPD-order ``*_reference`` functions of the nocs protocol, float32 input and the
Chamfer distance's argument checks. Expected values are derived by hand (angles of rotations
about one axis, 3-4-5 distances) or by scipy's Rotation, independent of the code under test.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from selfsrpe.evaluation.errors import (
    chamfer_distance,
    rotation_errors_deg,
    rotation_errors_deg_reference,
    translation_errors_cm,
    translation_errors_cm_reference,
)

ROTATION_FUNCTIONS = [rotation_errors_deg, rotation_errors_deg_reference]


def _rot(axis: str, degrees: float) -> np.ndarray:
    return Rotation.from_euler(axis, degrees, degrees=True).as_matrix()


# Rx(40°) Ry(70°): the turn about y leaves the y axis alone, the tilt about x moves it by 40°.
TILTED = _rot("x", 40.0) @ _rot("y", 70.0)


@pytest.mark.parametrize("errors", ROTATION_FUNCTIONS)
def test_rotation_errors_pairwise_geodesic_and_y_axis_angles(errors):
    preds = np.stack([np.eye(3), _rot("z", 90.0), TILTED])
    gts = np.stack([np.eye(3), _rot("x", 30.0)])
    geodesic = np.array(
        [[Rotation.from_matrix(p @ g.T).magnitude() for g in gts] for p in preds]
    ) * 180 / np.pi
    out = errors(preds, gts, False)
    assert out.shape == (3, 2)
    np.testing.assert_allclose(out[:, 0], [0.0, 90.0, geodesic[2, 0]], atol=1e-6)
    np.testing.assert_allclose(out, geodesic, atol=1e-6)

    # Symmetric ground truth 0, not 1: column 0 is the geodesic angle, column 1 the y-axis angle.
    # y axes: I -> e_y; Rz(90) -> -e_x (90° from e_y); TILTED -> Rx(40) e_y (40° from e_y, 10° from
    # Rx(30) e_y); Rx(30) -> 30° from e_y.
    out = errors(preds, gts, np.array([False, True]))
    np.testing.assert_allclose(out[:, 0], geodesic[:, 0], atol=1e-6)
    np.testing.assert_allclose(out[:, 1], [30.0, 90.0, 10.0], atol=1e-6)
    # TILTED's geodesic angle to I is well above its 40° y-axis angle: the flag matters.
    assert geodesic[2, 0] > 70.0
    np.testing.assert_allclose(errors(TILTED, np.eye(3), True), [[40.0]], atol=1e-6)


@pytest.mark.parametrize("errors", ROTATION_FUNCTIONS)
def test_rotation_errors_clip_round_off_at_0_and_180_degrees(errors):
    # For this rotation (tr(R R^T) - 1) / 2 rounds above 1, and for the half turn F below -1:
    # unclipped, arccos would give NaN.
    R = Rotation.random(random_state=3).as_matrix()
    F = R @ _rot("x", 180.0)
    assert (np.trace(R @ R.T) - 1) / 2 > 1.0
    assert (np.trace(F @ R.T) - 1) / 2 < -1.0
    out = errors(np.stack([R, F]), R, False)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out[:, 0], [0.0, 180.0], atol=1e-5)


@pytest.mark.parametrize("errors", ROTATION_FUNCTIONS)
def test_y_axis_angle_ignores_column_lengths(errors):
    # SPD divides y1 . y2 by |y1| |y2| (its rotations come from sRT / cbrt(det)); scaled
    # rotations give the same y-axis angle.
    out = errors(3.0 * TILTED, 2.0 * np.eye(3), True)
    np.testing.assert_allclose(out, [[40.0]], atol=1e-6)


@pytest.mark.parametrize("errors", ROTATION_FUNCTIONS)
def test_rotation_errors_compute_float32_input_in_float64(errors):
    preds = np.stack([TILTED, _rot("z", 33.0)]).astype(np.float32)
    gts = np.stack([np.eye(3), _rot("y", 5.0)]).astype(np.float32)
    for sym in (False, True):
        out = errors(preds, gts, sym)
        assert out.dtype == np.float64
        np.testing.assert_allclose(
            out, errors(preds.astype(np.float64), gts.astype(np.float64), sym), rtol=1e-12, atol=1e-12
        )


@pytest.mark.parametrize("errors", [translation_errors_cm, translation_errors_cm_reference])
def test_translation_errors_pairwise_in_centimetres(errors):
    t_pred = np.array([[0.0, 0.0, 0.0], [0.3, 0.4, 0.0]])
    t_gt = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.2], [0.3, 0.0, 0.0]])
    out = errors(t_pred, t_gt)
    assert out.shape == (2, 3)
    # 3-4-5 and 5-12-13 triangles, in cm.
    np.testing.assert_allclose(out, [[0.0, 120.0, 30.0], [50.0, 130.0, 40.0]], rtol=1e-12)


@pytest.mark.parametrize("errors", [translation_errors_cm, translation_errors_cm_reference])
def test_translation_errors_compute_float32_input_in_float64(errors):
    t_pred = np.array([[0.1, 0.2, 0.3], [0.7, -0.1, 1.3]], dtype=np.float32)
    t_gt = np.array([[0.11, 0.19, 0.33]], dtype=np.float32)
    out = errors(t_pred, t_gt)
    assert out.dtype == np.float64
    np.testing.assert_allclose(
        out, errors(t_pred.astype(np.float64), t_gt.astype(np.float64)), rtol=1e-14, atol=0
    )


@pytest.mark.parametrize("a, b", [(np.zeros((0, 3)), np.ones((4, 3))), (np.ones((4, 3)), np.zeros((0, 3)))])
def test_chamfer_distance_rejects_one_empty_set_by_name(a, b):
    with pytest.raises(ValueError, match=r"non-empty point sets, got \d and \d points"):
        chamfer_distance(a, b)
