"""Matching and AP rules that a one-line change of the metric code would break (issue 9, item 5).

Each test names the fault it catches; each was checked to fail with that fault applied by hand:
- AP without the monotone precision envelope;
- pose candidates ordered by rotation only / in index order (instead of ascending degrees + cm);
- pose pre-match at IoU 0.25 instead of 0.1;
- the legacy IoU's symmetric loop turning the ground truth instead of the prediction;
- ``<`` instead of ``<=`` on the pose thresholds; ``>=`` instead of ``>`` on the IoU thresholds.
Also the protocols' differences: tie order, float32 IoU storage, categories without ground truth.
"""

from __future__ import annotations

import numpy as np
import pytest

from selfsrpe.evaluation import average_precision as ap
from selfsrpe.evaluation.average_precision import (GroundTruthBox, PredictedBox, average_precision, descending_order,
                                                   evaluate, match_by_overlap, match_by_pose_error)
from selfsrpe.evaluation.boxes import NOCS_CORNER_SIGNS
from selfsrpe.evaluation.legacy_nocs_iou import iou_3d_legacy_nocs
from selfsrpe.geometry.transforms import rotation_about_y

TIES = ("stable", "reference")


def random_rotation(seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@pytest.mark.parametrize("ties", TIES)
def test_ap_uses_the_monotone_precision_envelope(ties):
    # miss, hit, hit over 2 ground truths: precision 0, 1/2, 2/3 at recall 0, 1/2, 1. The envelope
    # lifts the precision at recall 1/2 to 2/3: AP = 2/3 (without it, 1/2 * 1/2 + 1/2 * 2/3 = 7/12).
    tp = np.array([False, True, True])
    got = average_precision(tp, np.array([0.9, 0.8, 0.7]), 2, ties)
    assert got == pytest.approx(2 / 3, abs=1e-7)


@pytest.mark.parametrize("ties", TIES)
def test_pose_candidates_are_ordered_by_degrees_plus_cm_not_by_rotation_alone(ties):
    # GT 0: 2°, 1 cm (sum 3); GT 1: 1°, 4 cm (sum 5). Both pass 10°10cm; the smaller sum wins.
    rot = np.array([[2.0, 1.0]])
    cm = np.array([[1.0, 4.0]])
    pred_match, gt_match = match_by_pose_error(rot, cm, np.array([10.0]), np.array([10.0]), ties)
    assert pred_match[0, 0, 0] == 0 and gt_match[0, 0].tolist() == [0, -1]


@pytest.mark.parametrize("ties", TIES)
def test_pose_candidates_are_ordered_by_degrees_plus_cm_not_by_index(ties):
    # GT 0: 3°, 3 cm (sum 6); GT 1: 1°, 1 cm (sum 2): GT 1 is taken, and the second prediction
    # (which only fits GT 0) then gets GT 0.
    rot = np.array([[3.0, 1.0], [3.0, 50.0]])
    cm = np.array([[3.0, 1.0], [3.0, 50.0]])
    pred_match, _ = match_by_pose_error(rot, cm, np.array([10.0]), np.array([10.0]), ties)
    assert pred_match[0, 0].tolist() == [1, 0]


def test_pose_prematch_is_at_iou_0_1():
    """(The nocs protocol's pre-match is pinned by the golden set D09, whose IoUs sit 1e-9 either side
    of 0.1; a legacy IoU below 0.25 with a good pose is hard to build: it is dominated by position.)"""
    assert ap.POSE_PREMATCH_IOU == 0.1
    # A concentric, identically posed copy at 0.55 of the scale: exact IoU 0.55^3 = 0.166 (between
    # 0.1 and 0.25); perfect pose. It enters the pose AP only with the pre-match at 0.1.
    R = random_rotation(3)
    g = GroundTruthBox("camera", R, np.array([0.02, -0.01, 0.9]), 0.3, np.array([0.6, 0.5, 0.62]))
    p = PredictedBox("camera", R, g.translation.copy(), 0.55 * g.scale, g.size.copy(), 0.9)
    r = evaluate([[g]], [[p]])
    assert r.num_pose_ground_truth["camera"] == 1
    assert r.pose_ap("camera", 10, 10) == pytest.approx(1.0)
    assert r.iou_ap("camera", 0.25) == 0.0


def reference_compute_3d_iou_new(RT_1, RT_2, scales_1, scales_2, symmetric):
    """A transcription of NOCS ``compute_3d_iou_new`` (the test's oracle): the PREDICTION (first
    argument) is turned about its own y axis, 20 steps of 18°."""
    def get_3d_bbox(scale):
        return (NOCS_CORNER_SIGNS * np.asarray(scale) / 2).T  # (3, 8)

    def transform(coords, RT):
        return (RT @ np.vstack([coords, np.ones((1, coords.shape[1]))]))[:3]

    def asymmetric_3d_iou(RT_1, RT_2):
        b1, b2 = transform(get_3d_bbox(scales_1), RT_1), transform(get_3d_bbox(scales_2), RT_2)
        max1, min1, max2, min2 = np.amax(b1, 0), np.amin(b1, 0), np.amax(b2, 0), np.amin(b2, 0)
        overlap_min, overlap_max = np.maximum(min1, min2), np.minimum(max1, max2)
        if np.amin(overlap_max - overlap_min) < 0:
            inter = 0
        else:
            inter = np.prod(overlap_max - overlap_min)
        union = np.prod(max1 - min1) + np.prod(max2 - min2) - inter
        return inter / union

    if not symmetric:
        return asymmetric_3d_iou(RT_1, RT_2)
    best = 0
    for i in range(20):
        turn = np.eye(4)
        turn[:3, :3] = rotation_about_y(2 * np.pi * i / 20)
        best = max(best, asymmetric_3d_iou(RT_1 @ turn, RT_2))
    return best


def test_legacy_iou_turns_the_prediction_about_its_own_y_axis():
    differs = 0
    for seed in range(6):
        rng = np.random.default_rng(seed)
        g = GroundTruthBox("bottle", random_rotation(10 + seed), np.array([0.1, 0.05, 0.8]), 0.25,
                           rng.uniform(0.3, 0.8, 3), True)
        p = PredictedBox("bottle", random_rotation(20 + seed), g.translation + rng.normal(0, 0.02, 3), 0.24,
                         rng.uniform(0.3, 0.8, 3))
        RT = lambda b: np.block([[b.scale * b.rotation, b.translation[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])
        want = reference_compute_3d_iou_new(RT(p), RT(g), p.size, g.size, True)
        assert iou_3d_legacy_nocs(p, g, True) == pytest.approx(want, abs=1e-12)
        # turning the ground truth instead gives another number for these pairs
        turned_gt = max(reference_compute_3d_iou_new(RT(p), RT(g) @ np.block(
            [[rotation_about_y(2 * np.pi * i / 20), np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]),
            p.size, g.size, False) for i in range(20))
        differs += abs(turned_gt - want) > 1e-6
    assert differs >= 3


@pytest.mark.parametrize("ties", TIES)
def test_pose_thresholds_admit_equality(ties):
    # exactly 5° and 2 cm pass 5°2cm (NOCS: `> threshold` rejects, equality passes)
    pred_match, _ = match_by_pose_error(np.array([[5.0]]), np.array([[2.0]]), np.array([4.0, 5.0]),
                                        np.array([1.5, 2.0]), ties)
    assert pred_match[:, :, 0].tolist() == [[-1, -1], [-1, 0]]


@pytest.mark.parametrize("float32", (False, True))
def test_iou_thresholds_need_strictly_greater(float32):
    pred_match, gt_match = match_by_overlap(np.array([[0.5]]), np.array([0.25, 0.5, 0.75]),
                                            "reference" if float32 else "stable", float32)
    assert pred_match[:, 0].tolist() == [0, -1, -1] and gt_match[:, 0].tolist() == [0, -1, -1]


def test_float32_iou_storage_is_nocs_only():
    # 0.5 + 1e-8 rounds to 0.5 in float32: passes 0.5 in the corrected protocol, not in nocs.
    iou = np.array([[0.5 + 1e-8]])
    assert match_by_overlap(iou, np.array([0.5]))[0][0, 0] == 0
    assert match_by_overlap(iou, np.array([0.5]), "reference", float32=True)[0][0, 0] == -1


def test_tie_rules():
    scores = np.array([1.0, 0.5, 1.0, 1.0, 0.5])
    # corrected: ties in input order
    assert descending_order(scores, "stable").tolist() == [0, 2, 3, 1, 4]
    # nocs: the references' own call, whatever this NumPy build makes of it
    assert descending_order(scores, "reference").tolist() == np.argsort(scores)[::-1].tolist()
    with pytest.raises(ValueError, match="ties"):
        descending_order(scores, "random")
    # equal scores, hit then miss over one ground truth: the hit ranks first in the corrected rule
    assert average_precision(np.array([True, False]), np.ones(2), 1, "stable") == pytest.approx(1.0)
    assert average_precision(np.array([False, True]), np.ones(2), 1, "stable") == pytest.approx(0.5)


def test_categories_without_ground_truth():
    R = random_rotation(5)
    bottle = GroundTruthBox("bottle", R, np.array([0.0, 0.0, 0.8]), 0.2, np.array([0.4, 0.8, 0.4]), True)
    hit = PredictedBox("bottle", R, bottle.translation.copy(), 0.2, bottle.size.copy(), 0.9)
    stray = PredictedBox("can", R, np.array([0.3, 0.0, 0.8]), 0.1, np.array([0.5, 0.6, 0.5]), 0.5)
    corrected = evaluate([[bottle]], [[hit, stray]])
    assert corrected.categories == ("bottle",) and corrected.unscored_categories == ("can",)
    assert corrected.iou_ap("mean", 0.5) == pytest.approx(1.0)
    # nocs: every category is a row; no GT and no prediction gives 0, predictions without GT NaN
    nocs = evaluate([[bottle]], [[hit]], protocol="nocs")
    assert nocs.categories == ap.NOCS_CATEGORIES
    assert nocs.iou_ap("bowl", 0.5) == 0.0 and nocs.iou_ap("mean", 0.5) == pytest.approx(1 / 6)
    assert nocs.pose_ap("mean", 10, 10) == pytest.approx(1 / 6)
    nocs = evaluate([[bottle]], [[hit, stray]], protocol="nocs")
    assert np.isnan(nocs.iou_ap("can", 0.5)) and np.isnan(nocs.iou_ap("mean", 0.5))
    assert nocs.pose_ap("can", 10, 10) == 0.0


def test_unknown_protocol_is_named():
    with pytest.raises(ValueError, match="protocol must be one of corrected, nocs"):
        evaluate([[]], [[]], protocol="spd")


def test_nocs_recall_is_float32_as_in_the_references():
    # one hit over 3 ground truths: AP = recall = 1/3, which the references hold in float32
    tp, scores = np.array([True]), np.array([0.5])
    assert average_precision(tp, scores, 3, "reference") == float(np.float32(1 / 3)) != 1 / 3
    assert average_precision(tp, scores, 3, "stable") == 1 / 3


# ------------------------------------------------------------ survivors of the mutation run (issue 9, item 4)
# Ties among more than 16 values: NumPy's default sort is then not stable (below 16 it is an
# insertion sort, stable by accident), so these tell the stable rule from the default sort.
_K = np.arange(100)
_TWO_LEVELS = np.where(_K % 5 == 0, 3.0, 1.0)  # 20 equal high values at 0, 5, ..., 95


def test_descending_order_is_stable_by_default_on_many_ties():
    expected = np.concatenate([_K[_K % 5 == 0], _K[_K % 5 != 0]])  # the 3s in index order, then the 1s
    np.testing.assert_array_equal(descending_order(_TWO_LEVELS), expected)
    np.testing.assert_array_equal(descending_order(_TWO_LEVELS, "stable"), expected)


def test_overlap_matching_visits_the_later_of_many_tied_ground_truths_first():
    # One prediction, 100 ground truths; the best IoU 0.7 is shared by indices 0, 5, ..., 95.
    overlaps = np.where(_K % 5 == 0, 0.7, 0.2)[None, :]
    np.testing.assert_allclose(overlaps[0, :6], [0.7, 0.2, 0.2, 0.2, 0.2, 0.7])
    pred_match, gt_match = ap.match_by_overlap(overlaps, np.array([0.5]))
    np.testing.assert_array_equal(pred_match, [[95]])
    pred_match, _ = ap.match_by_overlap(overlaps, np.array([0.5]), "reference")
    np.testing.assert_array_equal(pred_match, [[np.argsort(overlaps[0])[::-1][0]]])  # NOCS's own rule


def test_pose_matching_takes_many_tied_ground_truths_in_index_order():
    # Five predictions with the same errors to 100 ground truths: 2° at indices not divisible by
    # 5, 7° at the others, 0 cm. In score order each takes the next unmatched smallest sum.
    rot = np.tile(np.where(_K % 5 == 0, 7.0, 2.0), (5, 1))
    pred_match, _ = ap.match_by_pose_error(rot, np.zeros_like(rot), np.array([10.0]), np.array([5.0]))
    np.testing.assert_array_equal(pred_match[0, 0], [1, 2, 3, 4, 6])
    pred_match, _ = ap.match_by_pose_error(rot, np.zeros_like(rot), np.array([10.0]), np.array([5.0]), "reference")
    np.testing.assert_array_equal(pred_match[0, 0], np.argsort(rot[0])[:5])  # NOCS's own rule


@pytest.mark.parametrize("ties", TIES)
def test_overlap_matching_falls_back_to_the_second_best_ground_truth(ties):
    pred_match, gt_match = ap.match_by_overlap(np.array([[0.9, 0.2], [0.9, 0.6]]), np.array([0.5]), ties)
    np.testing.assert_array_equal(pred_match, [[0, 1]])
    np.testing.assert_array_equal(gt_match, [[0, 1]])


def test_the_pose_prematch_threshold_is_recorded():
    g = _box("mug", [0, 0, 1])
    assert evaluate([[g]], [[_box("mug", [0, 0, 1], 0.9)]], iou_pose_threshold=0.25).iou_pose_threshold == 0.25


def test_a_matched_prediction_or_ground_truth_is_not_matched_again():
    # Partner index 0 is a match (only -1 is "unmatched"): prediction 0 takes ground truth 0 and
    # not also ground truth 1; ground truth 0, taken by prediction 0, is not taken by prediction 1.
    pred_match, gt_match = ap.match_by_overlap(np.array([[0.9, 0.8]]), np.array([0.5]))
    np.testing.assert_array_equal(pred_match, [[0]])
    np.testing.assert_array_equal(gt_match, [[0, -1]])
    pose_pred, pose_gt = ap.match_by_pose_error(np.ones((2, 1)), np.ones((2, 1)), np.array([5.0]), np.array([5.0]))
    np.testing.assert_array_equal(pose_pred, [[[0, -1]]])
    np.testing.assert_array_equal(pose_gt, [[[0]]])
    for match in (pred_match, gt_match, pose_pred, pose_gt):
        assert np.issubdtype(match.dtype, np.integer)  # partner indices, usable as indices


def test_overlap_matching_without_thresholds_matches_nothing():
    pred_match, gt_match = ap.match_by_overlap(np.array([[0.9, 0.8]]), np.zeros(0))
    assert pred_match.shape == (0, 1) and gt_match.shape == (0, 2)


def _hand_result() -> ap.AveragePrecisionResult:
    table = np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6], [0.7, 0.8, 0.9]])  # (D, S) = (3, 3)
    return ap.AveragePrecisionResult(
        categories=("mug",), unscored_categories=(), iou_thresholds=np.array([0.0, 0.5, 1.0]),
        degree_thresholds=np.array([0.0, 5.0, 360.0]), shift_thresholds_cm=np.array([0.0, 2.0, 100.0]),
        iou_aps={"mug": np.array([0.9, 0.5, 0.1])}, legacy_iou_aps={"mug": np.array([0.8, 0.4, 0.0])},
        pose_aps={"mug": table}, mean_iou_ap=np.array([0.6, 0.3, 0.2]),
        mean_legacy_iou_ap=np.array([0.7, 0.35, 0.05]), mean_pose_ap=table / 2,
        num_ground_truth={"mug": 1}, num_predictions={"mug": 1}, num_pose_ground_truth={"mug": 1})


def test_curves_are_the_tables_in_percent_by_hand():
    thresholds, curves = _hand_result().curves()
    np.testing.assert_array_equal(thresholds["rotation"], [0.0, 5.0])
    np.testing.assert_array_equal(thresholds["translation"], [0.0, 2.0])
    # rotation: the last column (any translation) without its "any" row; translation: the last row.
    np.testing.assert_allclose(curves["mug"]["iou"], [90.0, 50.0, 10.0])
    np.testing.assert_allclose(curves["mug"]["rotation"], [30.0, 60.0])
    np.testing.assert_allclose(curves["mug"]["translation"], [70.0, 80.0])
    np.testing.assert_allclose(curves["mean"]["iou"], [60.0, 30.0, 20.0])
    np.testing.assert_allclose(curves["mean"]["rotation"], [15.0, 30.0])
    np.testing.assert_allclose(curves["mean"]["translation"], [35.0, 40.0])


def test_iou_ap_reads_the_legacy_rows_of_categories_and_mean():
    result = _hand_result()
    assert result.iou_ap("mug", 0.5) == 0.5 and result.iou_ap("mug", 0.5, legacy=True) == 0.4
    assert result.iou_ap("mean", 0.5) == 0.3 and result.iou_ap("mean", 0.5, legacy=True) == 0.35


def _box(cls, t, score=None, R=None, sym=False):
    R = np.eye(3) if R is None else R
    size = np.array([0.6, 0.5, 0.62])
    if score is None:
        return GroundTruthBox("mug", R, np.asarray(t, dtype=float), 0.2, size, sym)
    return PredictedBox("mug", R, np.asarray(t, dtype=float), 0.2, size, score)


def test_pose_prematch_with_the_legacy_iou_and_pose_ap_0_without_prematched_ground_truth():
    # 20 cm along z: exact IoU 0, legacy NOCS IoU 0.21 (> 0.1). Pose error 0°, 20 cm.
    R = random_rotation(3)
    g = GroundTruthBox("camera", R, np.array([0.02, -0.01, 0.9]), 0.3, np.array([0.6, 0.5, 0.62]))
    p = PredictedBox("camera", R, g.translation + [0.0, 0.0, 0.2], 0.3, g.size.copy(), 0.9)
    exact = evaluate([[g]], [[p]])
    assert exact.iou_ap("camera", 0.1) == 0.0 and exact.iou_ap("camera", 0.1, legacy=True) == 1.0
    assert exact.num_pose_ground_truth["camera"] == 0
    assert exact.pose_ap("camera", 360, 100) == 0.0  # documented 0, not NaN
    legacy = evaluate([[g]], [[p]], prematch_with_legacy_iou=True)
    assert legacy.num_pose_ground_truth["camera"] == 1
    assert legacy.pose_ap("camera", 360, 100) == 1.0 and legacy.pose_ap("camera", 10, 10) == 0.0
    assert legacy.iou_ap("camera", 0.1) == 0.0  # the IoU APs do not change


def test_several_images_and_groups_by_hand():
    # True positives are exact copies of a ground truth (IoU 1); the others lie 0.5 m or more from
    # every box of their image. In score order: .95 TP, .9 TP, .8 FP, .7 TP, .6 FP over 4 ground
    # truths: AP = (1 + 1 + 3/4) / 4.
    gts = [[_box("mug", [0, 0, 1])], [_box("mug", [0.5, 0, 1]), _box("mug", [-0.5, 0, 1])], [_box("mug", [0, -0.5, 1])]]
    preds = [[_box("mug", [0, 0, 1], 0.9), _box("mug", [1, 0, 1], 0.8)],
             [_box("mug", [0, 1, 1], 0.6), _box("mug", [-0.5, 0, 1], 0.7)],
             [_box("mug", [0, -0.5, 1], 0.95)]]
    r = evaluate(gts, preds)
    assert r.num_predictions["mug"] == 5 and r.num_ground_truth["mug"] == 4
    assert r.iou_ap("mug", 0.5) == pytest.approx((1 + 1 + 3 / 4) / 4, abs=1e-12)
    assert r.pose_ap("mug", 5, 2) == pytest.approx(1.0)  # the 3 pre-matched pairs, all perfect


def test_tied_scores_keep_the_estimators_order_in_the_corrected_protocol():
    # 20 predictions with one score; only the first is a copy of the ground truth: ranked first.
    preds = [_box("mug", [0, 0, 1], 0.5)] + [_box("mug", [k + 1.0, 0, 1], 0.5) for k in range(19)]
    r = evaluate([[_box("mug", [0, 0, 1])]], [preds])
    assert r.iou_ap("mug", 0.5) == 1.0


def test_scored_unscored_and_default_categories():
    r = evaluate([[_box("mug", [0, 0, 1])]], [[_box("mug", [0, 0, 1], 0.9),
                                               PredictedBox("bowl", np.eye(3), np.ones(3), 0.2, np.ones(3) / 3, 0.5)]],
                 categories=["mug", "bowl", "can"])
    assert r.categories == ("mug",) and r.unscored_categories == ("bowl",)
    assert r.protocol == "corrected" and r.iou_pose_threshold == 0.1
    widget = GroundTruthBox("widget", np.eye(3), np.array([0.0, 0, 1]), 0.2, np.ones(3) / 3)
    r = evaluate([[widget, _box("mug", [1, 0, 1])]], [[]])
    assert r.categories == ("mug", "widget")  # NOCS categories first, then the others
    assert evaluate([[]], [[]], protocol="nocs").protocol == "nocs"


def test_no_ground_truth_at_all_gives_nan_means_of_the_grid_shapes():
    r = evaluate([[]], [[_box("mug", [0, 0, 1], 0.9)]])
    assert r.categories == () and r.unscored_categories == ("mug",)
    assert r.mean_iou_ap.shape == (101,) and r.mean_legacy_iou_ap.shape == (101,)
    assert r.mean_pose_ap.shape == (62, 12)
    assert np.all(np.isnan(r.mean_iou_ap)) and np.all(np.isnan(r.mean_legacy_iou_ap)) and np.all(np.isnan(r.mean_pose_ap))


def test_mismatched_image_counts_are_named():
    with pytest.raises(ValueError, match=r"ground_truth has 1 images but predictions has 2; give one \(possibly empty\) list"):
        evaluate([[]], [[], []])


def test_nocs_protocol_uses_the_symmetry_flag_for_the_legacy_iou_and_the_rotation_error():
    # A y-symmetric ground truth and the prediction turned by -90° about its y axis: the legacy loop's
    # turn 5 (90°) restores it, and the rotation error about y is 0.
    g = _box("mug", [0.05, 0.02, 0.8], sym=True)
    p = _box("mug", [0.05, 0.02, 0.8], 0.9, R=rotation_about_y(-np.pi / 2))
    r = evaluate([[g]], [[p]], protocol="nocs")
    assert r.iou_ap("mug", 0.75) == 1.0
    assert r.pose_ap("mug", 5, 2) == 1.0


def _nocs_compute_ap_from_matches_scores(pred_match, pred_scores, num_gt):
    """NOCS utils.py ``compute_ap_from_matches_scores``, transcribed (the test's oracle)."""
    order = np.argsort(pred_scores)[::-1]
    pred_match = pred_match[order]
    precisions = np.cumsum(pred_match > -1) / (np.arange(len(pred_match)) + 1)
    recalls = np.cumsum(pred_match > -1).astype(np.float32) / num_gt
    precisions = np.concatenate([[0], precisions, [0]])
    recalls = np.concatenate([[0], recalls, [1]])
    for i in range(len(precisions) - 2, -1, -1):
        precisions[i] = np.maximum(precisions[i], precisions[i + 1])
    indices = np.where(recalls[:-1] != recalls[1:])[0] + 1
    return np.sum((recalls[indices] - recalls[indices - 1]) * precisions[indices])


def test_average_precision_per_threshold_row_and_reference_ties_match_nocs():
    rng = np.random.default_rng(7)
    scores = np.round(rng.uniform(0, 1, 60), 1)  # many ties among 60 values
    tp = rng.uniform(size=(3, 60)) < [[0.2], [0.5], [0.8]]
    expected = [_nocs_compute_ap_from_matches_scores(np.where(row, 0, -1), scores, 50) for row in tp]
    np.testing.assert_allclose(average_precision(tp, scores, 50, "reference"), expected, rtol=1e-6, atol=1e-12)


def test_average_precision_without_ground_truth_is_nan_even_without_predictions():
    # The documented "stable" value without ground truth: NaN, before the "no predictions: 0" rule.
    assert np.isnan(average_precision(np.zeros(0, dtype=bool), np.zeros(0), 0))
    assert average_precision(np.zeros(0, dtype=bool), np.zeros(0), 0, "reference") == 0.0


def test_symmetry_rotations_reach_the_exact_iou():
    # A y-symmetric ground truth, the prediction turned by 90° about y: the default grid k*pi/36
    # holds pi/2 (IoU 1); with one turn (0 only) the extents (0.6, 0.5, 0.62) meet (0.62, 0.5, 0.6):
    # IoU = 0.6*0.5*0.6 / (2*0.6*0.5*0.62 - 0.6*0.5*0.6) = 0.9375.
    g = _box("mug", [0.05, 0.02, 0.8], sym=True)
    p = _box("mug", [0.05, 0.02, 0.8], 0.9, R=rotation_about_y(np.pi / 2))
    assert evaluate([[g]], [[p]]).iou_ap("mug", 0.95) == 1.0
    one_turn = evaluate([[g]], [[p]], symmetry_rotations=1)
    assert one_turn.iou_ap("mug", 0.93) == 1.0 and one_turn.iou_ap("mug", 0.94) == 0.0


def test_nocs_protocol_reverses_two_tied_scores_twice():
    # NOCS ranks by np.argsort(scores)[::-1]: of two tied predictions the later comes first, once
    # within the image and once over the set, which restores the estimator's order: the copy of
    # the ground truth (given first) ranks first, AP 1 (0.5 if it were reversed only once).
    # (The other is at legacy IoU 0: 1 m to the side would still give the legacy IoU 0.64.)
    preds = [_box("mug", [0, 0, 1], 0.5), _box("mug", [2, 2, 4], 0.5)]
    r = evaluate([[_box("mug", [0, 0, 1])]], [preds], protocol="nocs")
    assert r.iou_ap("mug", 0.5) == 1.0


# Ties among 17 ground truths of one image and category (more than 16, where NumPy's default sort is
# not an insertion sort), in scenes where the legacy IoU cannot tell the boxes apart: cubes with
# extents 0.2 m and identity rotation centred at (x, -0.5, 1) for |x| < 0.05. Every corner then has
# z > x > y, so the legacy per-corner max and min over (x, y, z) are its z and y (README point 5 of
# the fixtures): moving a box along x leaves its legacy IoU with every other box unchanged, bit for
# bit (identical boxes: inter = union, IoU exactly 1). The translation error still sees the move.
_CUBE = np.ones(3) / np.sqrt(3.0)  # NOCS extents of a cube (unit diagonal); scale 0.2 * sqrt(3)


def _cube(x, score=None, scale=1.0):
    t = np.array([x, -0.5, 1.0])
    if score is None:
        return GroundTruthBox("camera", np.eye(3), t, scale * 0.2 * np.sqrt(3.0), _CUBE.copy())
    return PredictedBox("camera", np.eye(3), t, scale * 0.2 * np.sqrt(3.0), _CUBE.copy(), score)


def _pose_tie_scene():
    """17 ground truths, 17 predictions; returns (gts, preds, s, f): the stable and the reference
    (NOCS ``np.argsort(sum_degree_shift)[0]``) choice of the first prediction among its tied
    candidates, the ground truths 2..5.

    Every pair has a large IoU (exact: (0.2 - d) / (0.2 + d) >= 0.48 for a shift d <= 7 cm along x;
    legacy: 1), so the 17 predictions take the 17
    ground truths at IoU 0.1 whatever the order: all enter the pose matching. Prediction 0 sits at
    x = 0; its errors (0° everywhere) are 3 cm to ground truths 2..5 (at x = ±0.03) and 4 cm to the
    others (x = 0.04). The tied ground truth the reference takes first, f, is put at x = -0.03, where
    predictions 1..16 sit; the other tied ones at +0.03 (6 cm from them, 7 cm for the others).
    """
    row = np.full(17, 4.0)
    row[2:6] = 3.0  # prediction 0's degree + cm sums, by hand
    s = 2  # stable: the first of the tied sums
    f = int(np.argsort(row)[0])  # NOCS compute_match_from_degree_cm: np.argsort(sum_degree_shift)
    xs = np.where(row == 3.0, 0.03, 0.04)
    xs[f] = -0.03
    gts = [_cube(x) for x in xs]
    preds = [_cube(0.0, 1.0)] + [_cube(-0.03, 0.9 - 0.01 * k) for k in range(16)]
    return gts, preds, s, f


def test_pose_ties_among_17_candidates_follow_each_protocols_rule():
    # At 5°5cm prediction 0 takes a tied ground truth. If it takes f, predictions 1..16 find none
    # within 5 cm: one hit over 17 ground truths, AP 1/17. If it takes another, prediction 1 takes f:
    # AP 2/17. corrected: the stable rule takes s = 2; nocs: the reference's argsort, f.
    gts, preds, s, f = _pose_tie_scene()
    corrected = evaluate([gts], [preds])
    nocs = evaluate([gts], [preds], protocol="nocs")
    assert corrected.num_pose_ground_truth["camera"] == nocs.num_pose_ground_truth["camera"] == 17
    assert corrected.pose_ap("camera", 5, 5) == pytest.approx((1 if f == s else 2) / 17, abs=1e-7)
    assert nocs.pose_ap("camera", 5, 5) == pytest.approx(1 / 17, abs=1e-7)
    # at 10 cm everything is within reach: 17 hits in either order
    assert corrected.pose_ap("camera", 5, 10) == pytest.approx(1.0)
    assert nocs.pose_ap("camera", 5, 10) == pytest.approx(1.0)


def test_this_numpy_breaks_the_pose_tie_unstably():
    # (So that the test above tells the two rules apart here; on a build whose default sort keeps
    # these ties in order it still holds, with both protocols at 1/17.)
    _, _, s, f = _pose_tie_scene()
    if f == s:
        pytest.skip("this NumPy build sorts these 17 values stably")
    assert f != s


def test_iou_ties_among_17_ground_truths_follow_the_reference_order_under_nocs():
    # One prediction at x = 0; ground truths 0..2 are cubes of its size (legacy IoU exactly 1, tied),
    # 3..16 are 0.9 times smaller (a lower IoU). NOCS compute_3d_matches visits the ground truths in
    # np.argsort(overlaps[i])[::-1] order (overlaps in float32) and takes the first above the
    # threshold: that one (f) is put at x = 0, the two other tied ones at x = 0.04. The pose
    # pre-match keeps the taken ground truth only: error 0 cm (pose AP 1 at 5°2cm) if it is f,
    # 4 cm (AP 0) otherwise; the stable order would take ground truth 2.
    from selfsrpe.evaluation.legacy_nocs_iou import iou_3d_legacy_nocs_matrix

    gts = [_cube(0.04 if j < 3 else 0.0, scale=1.0 if j < 3 else 0.9) for j in range(17)]
    pred = _cube(0.0, 1.0)
    overlaps = iou_3d_legacy_nocs_matrix([pred], gts, np.zeros(17, dtype=bool)).astype(np.float32)[0]
    assert overlaps[:3].tolist() == [1.0, 1.0, 1.0] and (overlaps[3:] < 1.0).all()
    f = int(np.argsort(overlaps)[::-1][0])
    gts[f] = _cube(0.0)
    r = evaluate([gts], [[pred]], protocol="nocs")
    assert r.num_pose_ground_truth["camera"] == 1
    assert r.pose_ap("camera", 5, 2) == 1.0
    assert r.pose_ap("camera", 5, 5) == 1.0


def _legacy_copy_at(target):
    """A ground truth and a concentric, larger prediction (same rotation) whose legacy IoU is
    ``target`` to about 1e-15 (bisection on the prediction's scale, 1 to 10 times the ground
    truth's, over which the legacy IoU falls from 1 to 0.006)."""
    from selfsrpe.evaluation.legacy_nocs_iou import iou_3d_legacy_nocs

    g = _cube(0.0)
    lo, hi = 1.0, 10.0
    for _ in range(100):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if iou_3d_legacy_nocs(_cube(0.0, 1.0, mid), g, False) > target else (lo, mid)
    p = _cube(0.0, 1.0, lo)
    return g, p, iou_3d_legacy_nocs(p, g, False)


def test_nocs_protocol_stores_the_legacy_iou_in_float32_at_a_threshold_float32_holds():
    # float64 IoU 0.5 + 1e-8 is above 0.5 but rounds to 0.5 in float32 (the step there is 2^-24):
    # the references' float32 overlaps do not pass 0.5 (fixtures README point 4, set D06), the
    # corrected protocol's float64 legacy IoU does.
    g, p, iou = _legacy_copy_at(0.5 + 1e-8)
    assert 0.5 < iou < 0.5 + 2.0 ** -25 and np.float32(iou) == 0.5
    nocs = evaluate([[g]], [[p]], protocol="nocs")
    assert nocs.iou_ap("camera", 0.5) == 0.0 and nocs.iou_ap("camera", 0.49) == 1.0
    assert evaluate([[g]], [[p]]).iou_ap("camera", 0.5, legacy=True) == 1.0


def test_nocs_protocol_compares_with_float32_thresholds_at_0_1():
    # float64 IoU 0.1 + 1e-9 rounds to float32(0.1) = 0.10000000149: compared with the threshold in
    # float32 too (the documented rule: NumPy 2 casts the Python-float threshold, the fixtures'
    # primary configuration), it does not pass 0.1; the pose pre-match at 0.1 keeps nothing. In
    # float64 (IoU or threshold) it passes.
    g, p, iou = _legacy_copy_at(0.1 + 1e-9)
    assert 0.1 < iou and np.float32(iou) == np.float32(0.1)
    nocs = evaluate([[g]], [[p]], protocol="nocs")
    assert nocs.iou_ap("camera", 0.1) == 0.0 and nocs.iou_ap("camera", 0.09) == 1.0
    assert nocs.num_pose_ground_truth["camera"] == 0
    corrected = evaluate([[g]], [[p]], prematch_with_legacy_iou=True)
    assert corrected.iou_ap("camera", 0.1, legacy=True) == 1.0
    assert corrected.num_pose_ground_truth["camera"] == 1
