"""Metric boxes of selfsrpe.evaluation.boxes: the input forms the IoUs accept.

Expected corners are written out by hand (a box turned by 90° about z), and float32 input must
give the float64 products of the same numbers.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from selfsrpe.evaluation.boxes import BoxArrays, box_corners

RZ90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # x -> y, y -> -x


def test_box_corners_by_hand_with_column_vectors():
    # Extents 2 * (0.3, 0.2, 0.1) / 2 -> half extents (0.3, 0.2, 0.1); Rz90 maps (x, y, z) to (-y, x, z).
    t = np.array([1.0, 2.0, 3.0])
    half = np.array([0.3, 0.2, 0.1])
    signs = [(1, 1, 1), (1, 1, -1), (-1, 1, 1), (-1, 1, -1), (1, -1, 1), (1, -1, -1), (-1, -1, 1), (-1, -1, -1)]
    expected = np.array([[-sy * half[1], sx * half[0], sz * half[2]] for sx, sy, sz in signs]) + t
    # size and t as (3, 1) columns (t as sliced from a 4x4 sRT), R as a flat 9-vector.
    got = box_corners(2.0, np.array([[0.3], [0.2], [0.1]]), RZ90.ravel(), t[:, None])
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-15)
    assert got.shape == (8, 3) and got.dtype == np.float64


def test_box_corners_compute_float32_input_in_float64():
    size = np.array([0.3, 0.7, 0.11], dtype=np.float32)
    t = np.array([0.1, -0.2, 0.9], dtype=np.float32)
    got = box_corners(0.37, size, RZ90.astype(np.float32), t)
    expected = box_corners(0.37, size.astype(np.float64), RZ90, t.astype(np.float64))
    np.testing.assert_array_equal(got, expected)
    assert got.dtype == np.float64


@dataclasses.dataclass
class _Box:
    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    size: np.ndarray


def test_stack_takes_float32_fields_in_float64():
    boxes = [_Box(np.eye(3, dtype=np.float32), np.array([0.1, 0.2, 0.3], dtype=np.float32), np.float32(0.3),
                  np.array([0.3, 0.7, 0.11], dtype=np.float32)) for _ in range(2)]
    arrays = BoxArrays.stack(boxes)
    for field in (arrays.scale, arrays.size, arrays.rotation, arrays.translation):
        assert field.dtype == np.float64
    # The extents are float64 products of the float32 numbers (not float32 products).
    expected = np.float64(np.float32(0.3)) * np.array([0.3, 0.7, 0.11], dtype=np.float32).astype(np.float64)
    np.testing.assert_array_equal(arrays.extents, [expected, expected])


def test_stack_of_no_boxes_has_the_field_shapes():
    arrays = BoxArrays.stack([])
    assert arrays.scale.shape == (0,) and arrays.size.shape == (0, 3)
    assert arrays.rotation.shape == (0, 3, 3) and arrays.translation.shape == (0, 3)
    assert arrays.extents.shape == (0, 3) and len(arrays) == 0
