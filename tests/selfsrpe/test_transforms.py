"""The one rotation module (selfsrpe.geometry.transforms) against scipy, and its single use."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from selfsrpe.geometry.transforms import (axis_angle_to_matrix, quaternion_to_matrix, rotation_about_y,
                                          rotation_angle, rotation_vector_to_matrix, skew)

SELFSRPE = Path(__file__).resolve().parents[2] / "selfsrpe"


def test_rotations_match_scipy():
    rng = np.random.default_rng(0)
    w = rng.normal(size=(50, 3))
    w[0] = 0.0
    assert np.allclose(rotation_vector_to_matrix(w), Rotation.from_rotvec(w).as_matrix(), atol=1e-12)
    axes, angles = rng.normal(size=(50, 3)), rng.uniform(-4, 4, 50)
    unit = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    expected = Rotation.from_rotvec(unit * angles[:, None]).as_matrix()
    assert np.allclose(axis_angle_to_matrix(axes, angles), expected, atol=1e-12)
    assert np.allclose(axis_angle_to_matrix(axes[3], angles[3]), expected[3], atol=1e-12)
    assert np.allclose(rotation_about_y(angles), Rotation.from_euler("y", angles[:, None]).as_matrix(), atol=1e-12)
    assert rotation_about_y(0.3).shape == (3, 3) and rotation_about_y(np.zeros((2, 4))).shape == (2, 4, 3, 3)
    R = Rotation.from_rotvec(w).as_matrix()
    assert np.allclose(rotation_angle(R), Rotation.from_matrix(R).magnitude(), atol=1e-9)
    v, u = rng.normal(size=(7, 3)), rng.normal(size=(7, 3))
    assert np.allclose(np.einsum("kij,kj->ki", skew(v), u), np.cross(v, u))
    with pytest.raises(ValueError, match="zero length"):
        axis_angle_to_matrix(np.zeros(3), 1.0)


def test_quaternion_to_matrix_is_scipy_for_torch():
    q = torch.randn(20, 4, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    ref = Rotation.from_quat(q[:, [1, 2, 3, 0]].numpy()).as_matrix()
    assert np.allclose(quaternion_to_matrix(q).numpy(), ref, atol=1e-12)


def test_no_other_selfsrpe_module_writes_its_own_rotation():
    """Rotation about y, Rodrigues / axis-angle, skew matrices and the rotation angle are defined
    in selfsrpe/geometry/transforms.py only (issue 8, item 9)."""
    own = re.compile(r"^\s*def \w*(yaw|about_y|rodrigues|axis_angle|skew|rotation_angle|quaternion_to_matrix)\w*\(",
                     re.MULTILINE)
    offenders = sorted(str(p.relative_to(SELFSRPE)) for p in SELFSRPE.rglob("*.py")
                       if p.name != "transforms.py" and own.search(p.read_text()))
    assert offenders == [], f"rotation helpers written again in {offenders}; use selfsrpe.geometry.transforms"
