"""The LEGACY NOCS IoU against a line-by-line port of NOCS ``utils.py`` ``compute_3d_iou_new``.

test_nocs_reference.py checks it on the stored outputs of the references; here the port below
(``get_3d_bbox``, ``transform_coordinates_3d``, ``asymmetric_3d_iou`` and the symmetric loop, as
in hughw19/NOCS_CVPR2019) is the independent computation, on cases the stored pairs lack:
disjoint boxes whose per-corner overlaps have an even number of negative factors, a zero union,
more pairs than one chunk of 4096, another number of turns, mismatched lengths.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from selfsrpe.evaluation.boxes import BoxArrays
from selfsrpe.evaluation.legacy_nocs_iou import iou_3d_legacy_nocs, iou_3d_legacy_nocs_matrix, iou_3d_legacy_nocs_pairs


# ------------------------------------------------------------------------ port of NOCS utils.py
def get_3d_bbox(scale):
    s = np.asarray(scale, dtype=np.float64)
    bbox_3d = np.array([[s[0] / 2, +s[1] / 2, s[2] / 2],
                        [s[0] / 2, +s[1] / 2, -s[2] / 2],
                        [-s[0] / 2, +s[1] / 2, s[2] / 2],
                        [-s[0] / 2, +s[1] / 2, -s[2] / 2],
                        [+s[0] / 2, -s[1] / 2, s[2] / 2],
                        [+s[0] / 2, -s[1] / 2, -s[2] / 2],
                        [-s[0] / 2, -s[1] / 2, s[2] / 2],
                        [-s[0] / 2, -s[1] / 2, -s[2] / 2]])
    return bbox_3d.transpose()


def transform_coordinates_3d(coordinates, RT):
    coordinates = np.vstack([coordinates, np.ones((1, coordinates.shape[1]))])
    new_coordinates = RT @ coordinates
    return new_coordinates[:3, :] / new_coordinates[3, :]


def overlap_factors(RT_1, RT_2, scales_1, scales_2):
    bbox_3d_1 = transform_coordinates_3d(get_3d_bbox(scales_1), RT_1)
    bbox_3d_2 = transform_coordinates_3d(get_3d_bbox(scales_2), RT_2)
    bbox_1_max, bbox_1_min = np.amax(bbox_3d_1, axis=0), np.amin(bbox_3d_1, axis=0)
    bbox_2_max, bbox_2_min = np.amax(bbox_3d_2, axis=0), np.amin(bbox_3d_2, axis=0)
    overlap = np.minimum(bbox_1_max, bbox_2_max) - np.maximum(bbox_1_min, bbox_2_min)
    return overlap, bbox_1_max - bbox_1_min, bbox_2_max - bbox_2_min


def asymmetric_3d_iou(RT_1, RT_2, scales_1, scales_2):
    overlap, range_1, range_2 = overlap_factors(RT_1, RT_2, scales_1, scales_2)
    intersections = 0 if np.amin(overlap) < 0 else np.prod(overlap)
    union = np.prod(range_1) + np.prod(range_2) - intersections
    return intersections / union


def y_rotation_4x4(theta):
    RT = np.eye(4)
    RT[:3, :3] = [[math.cos(theta), 0, math.sin(theta)], [0, 1, 0], [-math.sin(theta), 0, math.cos(theta)]]
    return RT


def compute_3d_iou_new(RT_1, RT_2, scales_1, scales_2, symmetric, n=20):
    if not symmetric:
        return asymmetric_3d_iou(RT_1, RT_2, scales_1, scales_2)
    max_iou = 0
    for i in range(n):
        max_iou = max(max_iou, asymmetric_3d_iou(RT_1 @ y_rotation_4x4(2 * math.pi * i / float(n)), RT_2,
                                                 scales_1, scales_2))
    return max_iou


def sRT(box: BoxArrays, k: int) -> np.ndarray:
    RT = np.eye(4)
    RT[:3, :3] = box.scale[k] * box.rotation[k]
    RT[:3, 3] = box.translation[k]
    return RT


# ------------------------------------------------------------------------------------- cases
def random_boxes(n: int, seed: int, spread: float) -> BoxArrays:
    rng = np.random.default_rng(seed)
    size = rng.uniform(0.3, 1.0, (n, 3))
    size /= np.linalg.norm(size, axis=1, keepdims=True)
    return BoxArrays(scale=rng.uniform(0.1, 0.3, n), size=size,
                     rotation=Rotation.random(n, random_state=seed).as_matrix(),
                     translation=rng.uniform(-spread, spread, (n, 3)) + [0.0, 0.0, 0.8])


PREDS, GTS = random_boxes(60, 1, 0.6), random_boxes(60, 2, 0.6)


def reference_pairs(p: BoxArrays, g: BoxArrays, sym, n=20) -> np.ndarray:
    sym = np.broadcast_to(sym, (len(p),))
    return np.array([compute_3d_iou_new(sRT(p, k), sRT(g, k), p.size[k], g.size[k], sym[k], n)
                     for k in range(len(p))])


def test_cases_include_overlaps_and_disjoint_boxes_with_an_even_number_of_negative_factors():
    negatives = np.array([np.sum(overlap_factors(sRT(PREDS, k), sRT(GTS, k), PREDS.size[k], GTS.size[k])[0] < 0)
                          for k in range(len(PREDS))])
    assert np.any(negatives == 0)
    assert np.any((negatives > 0) & (negatives % 2 == 0))  # prod(overlap) > 0, yet disjoint
    assert np.any(negatives % 2 == 1)


@pytest.mark.parametrize("sym", [False, True, np.arange(60) % 3 == 0])
def test_pairs_equal_the_nocs_port(sym):
    expected = reference_pairs(PREDS, GTS, sym)
    assert np.all(expected >= 0) and np.any(expected > 0)
    np.testing.assert_allclose(iou_3d_legacy_nocs_pairs(PREDS, GTS, sym), expected, rtol=1e-9, atol=1e-12)


def test_matrix_equals_the_nocs_port_pair_by_pair():
    p, g = PREDS.take(np.arange(5)), GTS.take(np.arange(4))
    sym = np.array([True, False, True, False])
    expected = np.array([[compute_3d_iou_new(sRT(p, i), sRT(g, j), p.size[i], g.size[j], sym[j])
                          for j in range(4)] for i in range(5)])
    np.testing.assert_allclose(iou_3d_legacy_nocs_matrix(p, g, sym), expected, rtol=1e-9, atol=1e-12)


def test_the_number_of_turns_is_passed_on():
    # One turn (i = 0 only) is the asymmetric IoU; 7 turns are the port's loop with n = 7.
    p, g = PREDS.take(np.arange(12)), GTS.take(np.arange(12))
    one, seven, twenty = (reference_pairs(p, g, True, n) for n in (1, 7, 20))
    assert np.any(np.abs(seven - twenty) > 1e-6) and np.any(np.abs(one - seven) > 1e-6)
    np.testing.assert_allclose(iou_3d_legacy_nocs_pairs(p, g, True, n_rotations=7), seven, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(iou_3d_legacy_nocs_matrix(p.take([3]), g.take([3]), True, n_rotations=7),
                               [[seven[3]]], rtol=1e-9, atol=1e-12)
    for k in (0, 5):
        assert iou_3d_legacy_nocs(p.take(k), g.take(k), True, n_rotations=1) == pytest.approx(one[k], rel=1e-9, abs=1e-12)
        assert iou_3d_legacy_nocs(p.take(k), g.take(k), True, n_rotations=7) == pytest.approx(seven[k], rel=1e-9, abs=1e-12)


def test_more_pairs_than_two_chunks_of_4096():
    base = np.flatnonzero(reference_pairs(PREDS, GTS, False) > 0)[:8]
    assert len(base) == 8
    index = np.tile(base, 1026)  # 8208 pairs: indices 4096 and 8192.. lie in the 2nd and 3rd chunks
    expected = np.tile(reference_pairs(PREDS.take(base), GTS.take(base), False), 1026)
    got = iou_3d_legacy_nocs_pairs(PREDS.take(index), GTS.take(index), False)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-12)
    assert np.all(got[[4095, 4096, 4097, 8191, 8192, 8207]] > 0)


def _box_with_a_degenerate_corner(corner: int, c: float) -> BoxArrays:
    # NOCS corner 0 is (+,+,+) e/2: with t = (c, c, c) - e/2 that corner has x = y = z = c, so its
    # legacy "range" max - min is 0 and the product of the 8 ranges is 0.
    size = np.array([0.5, 0.375, 0.625])  # dyadic: the corner lands exactly on c
    assert corner == 0
    return BoxArrays(scale=np.array([0.25]), size=size[None], rotation=np.eye(3)[None],
                     translation=(np.full(3, c) - 0.25 * size / 2)[None])


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_a_zero_union_gives_0_without_warnings():
    # NOCS divides 0 by 0 here (nan); the legacy IoU documents 0.
    p, g = _box_with_a_degenerate_corner(0, 0.5), _box_with_a_degenerate_corner(0, 1.0)
    overlap, range_1, range_2 = overlap_factors(sRT(p, 0), sRT(g, 0), p.size[0], g.size[0])
    assert np.prod(range_1) == 0.0 and np.prod(range_2) == 0.0 and np.amin(overlap) < 0
    np.testing.assert_array_equal(iou_3d_legacy_nocs_pairs(p, g, False), [0.0])
    np.testing.assert_array_equal(iou_3d_legacy_nocs_pairs(p, p, False), [0.0])


def test_mismatched_lengths_are_named():
    with pytest.raises(ValueError, match="as many predictions as ground truths, got 3 and 2"):
        iou_3d_legacy_nocs_pairs(PREDS.take(np.arange(3)), GTS.take(np.arange(2)), False)
