"""Pose, box, shape metrics and the NOCS-style mAP on cases whose answers are known by hand."""

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection
from scipy.spatial.transform import Rotation

from selfsrpe.estimators.base import InstanceEstimate
from selfsrpe.evaluation import average_precision as ap
from selfsrpe.evaluation.average_precision import GroundTruthBox, PredictedBox, evaluate
from selfsrpe.geometry.transforms import rotation_about_y
from selfsrpe.evaluation.box_iou import (iou_3d, iou_3d_matrix, iou_3d_pairs, oriented_box_intersection_volumes,
                                         oriented_box_iou)
from selfsrpe.evaluation.boxes import box_corners
from selfsrpe.evaluation.errors import chamfer_distance, relative_scale_error, rotation_error_deg, translation_error_cm
from selfsrpe.evaluation.legacy_nocs_iou import iou_3d_legacy_nocs, iou_3d_legacy_nocs_matrix
from simgen import Y_SYMMETRIC_CATEGORIES
from simgen.dataset.ground_truth_reader import InstanceGroundTruth

CUBE = np.ones(3) / np.sqrt(3)  # NOCS extents of a cube (norm 1): metric side = scale / sqrt(3)


def rot(axis, degrees):
    axis = np.asarray(axis, float)
    return Rotation.from_rotvec(np.radians(degrees) * axis / np.linalg.norm(axis)).as_matrix()


def random_rotation(seed):
    return Rotation.random(random_state=seed).as_matrix()


def gt_box(category="camera", R=np.eye(3), t=(0, 0, 1.0), scale=0.2, size=(0.5, 0.6, 0.62), sym=False):
    size = np.asarray(size, float) / np.linalg.norm(size)
    return GroundTruthBox(category, np.asarray(R, float), np.asarray(t, float), float(scale), size, sym)


def pred_from(g, score=1.0, R=None, t=None, scale=None, category=None):
    return PredictedBox(category or g.category, g.rotation if R is None else R, g.translation if t is None else t,
                        g.scale if scale is None else scale, g.size, score)


def mug_truth(handle_visible, R=np.eye(3), t=(0.0, 0.0, 0.8)):
    size = np.array([0.6, 0.5, 0.4]) / np.linalg.norm([0.6, 0.5, 0.4])
    return InstanceGroundTruth(instance_id=1, category="mug", asset_id="mug_0", rotation=np.asarray(R, float),
                               translation=np.asarray(t, float), scale=0.15, size=size,
                               symmetry="y_unless_handle_visible", handle_visible=handle_visible, visible_fraction=0.5,
                               visible_pixels=500, observed=True)


# --------------------------------------------------------------------------------------------- pose errors

@pytest.mark.parametrize("degrees", [0.5, 3.0, 37.0, 90.0, 179.0])
def test_rotation_of_known_angle_gives_that_error(degrees):
    R_gt = random_rotation(1)
    R_pred = rot([0.3, -1.0, 0.5], degrees) @ R_gt
    assert rotation_error_deg(R_pred, R_gt, False) == pytest.approx(degrees, abs=1e-9)
    assert rotation_error_deg(R_gt, R_gt, False) == pytest.approx(0.0, abs=1e-9)


def test_symmetric_object_turned_about_y_scores_zero_and_a_tilt_still_counts():
    R_gt = random_rotation(2)
    turned = R_gt @ rotation_about_y(np.radians(70))  # about the object's own y axis
    assert rotation_error_deg(turned, R_gt, symmetric_about_y=True) == pytest.approx(0.0, abs=1e-9)
    assert rotation_error_deg(turned, R_gt, symmetric_about_y=False) == pytest.approx(70.0, abs=1e-9)
    tilted = R_gt @ rot([1, 0, 0], 12) @ rotation_about_y(np.radians(50))
    assert rotation_error_deg(tilted, R_gt, symmetric_about_y=True) == pytest.approx(12.0, abs=1e-9)


def test_mug_is_symmetric_only_when_its_handle_is_hidden():
    turned = rotation_about_y(np.radians(70))
    hidden, visible = mug_truth(handle_visible=False), mug_truth(handle_visible=True)
    assert hidden.symmetric_about_y and not visible.symmetric_about_y
    assert rotation_error_deg(turned, hidden.rotation, hidden.symmetric_about_y) == pytest.approx(0.0, abs=1e-9)
    assert rotation_error_deg(turned, visible.rotation, visible.symmetric_about_y) == pytest.approx(70.0, abs=1e-9)


def test_translation_and_scale_errors():
    assert translation_error_cm([0.03, 0.04, 1.0], [0.0, 0.0, 1.0]) == pytest.approx(5.0)
    assert relative_scale_error(0.3, 0.25) == pytest.approx(0.2)
    assert relative_scale_error(0.2, 0.25) == pytest.approx(0.2)


def test_box_corners_follow_nocs_order_and_metric_extents():
    size = np.array([1.0, 2.0, 2.0]) / 3.0
    corners = box_corners(0.3, size, np.eye(3), [0.1, 0.0, 1.0])
    assert corners.shape == (8, 3)
    np.testing.assert_allclose(corners[0], [0.1 + 0.05, 0.1, 1.1])  # (+,+,+) first, as get_3d_bbox
    np.testing.assert_allclose(corners[7], [0.1 - 0.05, -0.1, 0.9])  # (-,-,-) last
    R = random_rotation(3)
    c = box_corners(0.3, size, R, [0, 0, 0])
    np.testing.assert_allclose(np.ptp(c @ R, axis=0), 0.3 * size)  # extents s * size in the box frame


# --------------------------------------------------------------------------------------------- exact 3D IoU

def box(R=np.eye(3), t=(0, 0, 1.0), scale=np.sqrt(3), size=CUBE):
    return PredictedBox("x", np.asarray(R, float), np.asarray(t, float), float(scale), np.asarray(size, float))


def test_identical_boxes_have_iou_one():
    b = box(random_rotation(4), scale=0.25, size=np.array([0.3, 0.8, 0.52]) / np.linalg.norm([0.3, 0.8, 0.52]))
    assert iou_3d(b, b, False) == pytest.approx(1.0, abs=1e-12)
    assert iou_3d(b, b, True) == pytest.approx(1.0, abs=1e-12)


def test_disjoint_and_touching_boxes_have_iou_zero():
    a = box(t=(0, 0, 1))
    assert iou_3d(box(t=(3, 0, 1)), a, False) == 0.0
    # Bounding spheres meet, boxes do not, at any turn about y (half diagonal 0.71 + 0.5 < 1.3).
    assert iou_3d(box(t=(1.3, 0.1, 1)), a, True) == 0.0
    assert iou_3d(box(t=(1.0, 0, 1)), a, False) == pytest.approx(0.0, abs=1e-12)  # face contact
    assert iou_3d(box(t=(1.0, 1.0, 2)), a, False) == pytest.approx(0.0, abs=1e-12)  # corner contact


@pytest.mark.parametrize("k", [1.25, 1.5, 2.0])
def test_box_scaled_about_its_centre_has_iou_one_over_k_cubed(k):
    R = random_rotation(5)
    small = box(R, t=(0.1, -0.05, 0.9), scale=0.2, size=np.array([0.4, 0.7, 0.59]) / np.linalg.norm([0.4, 0.7, 0.59]))
    large = box(R, t=small.translation, scale=0.2 * k, size=small.size)
    assert iou_3d(large, small, False) == pytest.approx(1 / k ** 3, abs=1e-12)
    assert iou_3d(small, large, False) == pytest.approx(1 / k ** 3, abs=1e-12)


def test_unit_cubes_offset_by_half_a_side_have_iou_one_third():
    assert iou_3d(box(t=(0.5, 0, 1)), box(t=(0, 0, 1)), False) == pytest.approx(1 / 3, abs=1e-12)
    R = random_rotation(6)  # the same offset along the cubes' own x axis, in any common orientation
    assert iou_3d(box(R, t=R[:, 0] * 0.5), box(R, t=(0, 0, 0)), False) == pytest.approx(1 / 3, abs=1e-12)


def test_cube_turned_45_degrees_about_y_against_itself():
    # Cross-section: two squares of side a, one turned by 45°: a regular octagon of apothem a/2, area
    # 8 (a/2)² tan(22.5°) = 2 (√2 - 1) a². IoU = 2(√2-1) / (2 - 2(√2-1)) = 1/√2.
    turned = box(rotation_about_y(np.radians(45)))
    assert iou_3d(turned, box(), False) == pytest.approx(1 / np.sqrt(2), abs=1e-12)
    assert iou_3d(turned, box(), True) == pytest.approx(1.0, abs=1e-12)  # 45° is on the 5° grid


def test_symmetric_search_turns_the_prediction_about_its_own_y_axis():
    # Extents (1, 2, 3) turned 90° about y: x/z swapped, intersection 1*2*1, union 6 + 6 - 2 -> 0.2.
    g = box(size=np.array([1.0, 2.0, 3.0]) / np.sqrt(14), scale=np.sqrt(14))
    p = box(rotation_about_y(np.pi / 2), size=g.size, scale=g.scale)
    assert iou_3d(p, g, False) == pytest.approx(0.2, abs=1e-12)
    assert iou_3d(p, g, True) == pytest.approx(1.0, abs=1e-12)
    # A tilt of the y axis is not forgiven by the symmetry.
    tilted = box(rot([1, 0, 0], 30), size=g.size, scale=g.scale)
    assert iou_3d(tilted, g, True) < 0.9


def _reference_intersection_volume(ea, Ra, ta, eb, Rb, tb):
    """scipy HalfspaceIntersection + ConvexHull, an independent computation."""
    halfspaces = []
    for e, R, t in ((ea, Ra, ta), (eb, Rb, tb)):
        for k in range(3):
            n = R[:, k]
            halfspaces += [np.r_[n, -(n @ t) - e[k] / 2], np.r_[-n, n @ t - e[k] / 2]]
    H = np.array(halfspaces)
    A, b = H[:, :3], -H[:, 3]
    # Chebyshev centre: an interior point, and the radius of the largest inscribed ball.
    lp = linprog(np.r_[0, 0, 0, -1], A_ub=np.c_[A, np.linalg.norm(A, axis=1)], b_ub=b,
                 bounds=[(None, None)] * 3 + [(0, 10)])
    if lp.x is None or lp.x[3] < 1e-9:
        return 0.0
    return ConvexHull(HalfspaceIntersection(H, lp.x[:3]).intersections).volume


def test_exact_intersection_agrees_with_halfspace_intersection_on_random_boxes():
    rng = np.random.default_rng(7)
    K = 200
    ea, eb = rng.uniform(0.05, 0.3, (K, 3)), rng.uniform(0.05, 0.3, (K, 3))
    Ra, Rb = Rotation.random(K, random_state=8).as_matrix(), Rotation.random(K, random_state=9).as_matrix()
    ta, tb = rng.normal(0, 0.06, (K, 3)), rng.normal(0, 0.06, (K, 3))
    Rb[:40] = Ra[:40] @ np.stack([rotation_about_y(a) for a in rng.uniform(0, np.pi, 40)])  # shared y axis
    Rb[40:60], eb[40:60] = Ra[40:60], ea[40:60]  # parallel, equal boxes: coplanar faces
    volumes = oriented_box_intersection_volumes(ea, Ra, ta, eb, Rb, tb)
    reference = [_reference_intersection_volume(ea[k], Ra[k], ta[k], eb[k], Rb[k], tb[k]) for k in range(K)]
    np.testing.assert_allclose(volumes, reference, rtol=1e-7, atol=1e-12)
    assert (volumes > 0).sum() > K // 3


def test_nearly_coincident_boxes_are_exact_to_first_order():
    # A float32 copy of a pose (orthonormal only to ~1e-7) and tiny turns: thin slivers between
    # nearly coincident faces must neither vanish nor be counted twice.
    rng = np.random.default_rng(12)
    for k in range(50):
        R = random_rotation(200 + k)
        e = rng.uniform(0.05, 0.3, 3)
        t = rng.normal(0, 0.5, 3)
        assert oriented_box_iou(e, R, t, e, R.astype(np.float32), t.astype(np.float32)) == pytest.approx(1.0, abs=1e-5)
        for eps in (1e-9, 1e-7, 1e-5):
            turned = rot(rng.normal(size=3), np.degrees(eps)) @ R
            reference = _reference_intersection_volume(e, R, t, e, turned, t) / np.prod(e)
            volume = oriented_box_intersection_volumes(e, R, t, e, turned, t)[0] / np.prod(e)
            assert volume == pytest.approx(reference, abs=1e-6)
            assert 1 - volume <= 10 * eps * np.linalg.norm(e) / e.min()


def test_pairwise_and_matrix_ious_agree_with_single_calls():
    rng = np.random.default_rng(13)
    preds = [box(random_rotation(300 + k), rng.normal(0, 0.05, 3), 0.2, rng.uniform(0.3, 1, 3) / 1.2) for k in range(4)]
    gts = [box(random_rotation(400 + k), rng.normal(0, 0.05, 3), 0.2, rng.uniform(0.3, 1, 3) / 1.2) for k in range(3)]
    sym = np.array([True, False, True])
    m = iou_3d_matrix(preds, gts, sym)
    legacy = iou_3d_legacy_nocs_matrix(preds, gts, sym)
    for i, p in enumerate(preds):
        for j, g in enumerate(gts):
            assert m[i, j] == pytest.approx(iou_3d(p, g, sym[j]), abs=1e-12)
            assert legacy[i, j] == pytest.approx(iou_3d_legacy_nocs(p, g, sym[j]), abs=1e-12)
    np.testing.assert_allclose(iou_3d_pairs(preds[:3], gts, sym), np.diag(m[:3]), atol=1e-12)
    assert (m > 0).any()


def test_oriented_box_iou_of_nested_boxes():
    iou = oriented_box_iou([1, 1, 1], np.eye(3), [0, 0, 0], [2, 2, 2], np.eye(3), [0.2, 0.1, 0])
    assert iou == pytest.approx(1 / 8)


# --------------------------------------------------------------------------------------------- legacy IoU

def test_legacy_nocs_iou_reproduces_the_wrong_axis_formula_by_hand():
    # GT: unit cube at (0, 0, 2); prediction: shifted by 0.5 in x. NOCS takes max/min over x, y, z of
    # each corner (axis=0 of the 3x8 array). GT corners (+,+,+)...(-,-,-), as (max, min):
    # (2.5,.5) (1.5,.5) (2.5,-.5) (1.5,-.5) (2.5,-.5) (1.5,-.5) (2.5,-.5) (1.5,-.5): "volume" 2*1*(3*2)^3 = 432.
    # Prediction: (2.5,.5) (1.5,.5) (2.5,0) (1.5,0) (2.5,-.5) (1.5,-.5) (2.5,-.5) (1.5,-.5): 2*1*2.5*1.5*36 = 270,
    # and the 8-d overlap is the prediction's interval: 270. Legacy IoU = 270 / (432 + 270 - 270) = 0.625.
    g, p = box(t=(0, 0, 2)), box(t=(0.5, 0, 2))
    assert iou_3d_legacy_nocs(p, g, False) == pytest.approx(0.625, abs=1e-12)
    assert iou_3d(p, g, False) == pytest.approx(1 / 3, abs=1e-12)


def test_legacy_iou_differs_from_the_exact_one_and_depends_on_camera_position():
    turned = box(rotation_about_y(np.radians(45)), t=(0, 0, 2))
    assert iou_3d_legacy_nocs(box(t=(0, 0, 2)), box(t=(0, 0, 2)), False) == pytest.approx(1.0)
    assert abs(iou_3d_legacy_nocs(turned, box(t=(0, 0, 2)), False) - 1 / np.sqrt(2)) > 0.3
    # Moving both boxes together changes the legacy value, not the exact one.
    near = iou_3d_legacy_nocs(box(t=(0.5, 0, 2)), box(t=(0, 0, 2)), False)
    far = iou_3d_legacy_nocs(box(t=(0.5, 0, 5)), box(t=(0, 0, 5)), False)
    assert near != pytest.approx(far)
    assert iou_3d(box(t=(0.5, 0, 5)), box(t=(0, 0, 5)), False) == pytest.approx(1 / 3)


def test_legacy_symmetric_loop_turns_the_prediction_in_twentieths():
    # A 90° turn about y is undone by the loop's i = 15 turn (15 * 18° = 270°), restoring the corner order.
    g = box(size=np.array([1.0, 2.0, 3.0]) / np.sqrt(14), scale=0.2 * np.sqrt(14), t=(0.1, 0, 1))
    p = box(rotation_about_y(np.pi / 2), size=g.size, scale=g.scale, t=g.translation)
    assert iou_3d_legacy_nocs(p, g, True) == pytest.approx(1.0, abs=1e-9)
    assert iou_3d_legacy_nocs(p, g, False) < 0.9
    # A 45° turn is not on the 18° grid of the legacy loop, but on the 5° grid of the exact one.
    p45 = box(rotation_about_y(np.pi / 4), size=g.size, scale=g.scale, t=g.translation)
    assert iou_3d(p45, g, True) == pytest.approx(1.0, abs=1e-12)
    assert iou_3d_legacy_nocs(p45, g, True) < 1.0


# --------------------------------------------------------------------------------------------- Chamfer

def test_chamfer_of_identical_sets_is_zero():
    pts = np.random.default_rng(0).uniform(-0.5, 0.5, (500, 3))
    assert chamfer_distance(pts, pts) == 0.0


def test_chamfer_of_a_shifted_set_is_twice_the_squared_shift():
    grid = np.stack(np.meshgrid(*[np.arange(4.0)] * 3), -1).reshape(-1, 3)  # spacing 1 >> shift
    d = 0.1
    assert chamfer_distance(grid, grid + [0, d, 0]) == pytest.approx(2 * d ** 2)


def test_chamfer_is_mean_squared_per_direction_summed():
    a = np.zeros((1, 3))
    b = np.array([[0.0, 0, 0], [0.1, 0, 0]])
    # a -> b: 0; b -> a: mean(0, 0.1²) = 0.005; summed: 0.005 (not 0.05 = unsquared, not 0.0025 = averaged).
    assert chamfer_distance(a, b) == pytest.approx(0.005)
    assert chamfer_distance(b, a) == pytest.approx(0.005)


# --------------------------------------------------------------------------------------------- AP and matching

def test_threshold_grid_has_exact_decimal_points():
    assert ap.IOU_THRESHOLDS[25] == 0.25 and ap.IOU_THRESHOLDS[10] == 0.1 and ap.IOU_THRESHOLDS[7] == 0.07
    assert ap.threshold_index(ap.IOU_THRESHOLDS, 0.25) == 25
    assert ap.threshold_index(ap.IOU_THRESHOLDS, 0.1 + 0.15) == 25  # 0.25000000000000006
    assert ap.threshold_index(ap.IOU_THRESHOLDS, 0.75) == 75
    with pytest.raises(ValueError, match="0.255"):
        ap.threshold_index(ap.IOU_THRESHOLDS, 0.255)


def test_average_precision_by_hand():
    tp = np.array([True, False, True])
    scores = np.array([0.9, 0.8, 0.7])
    # precision 1, 1/2, 2/3 -> monotone 1, 2/3, 2/3; recall 1/2, 1/2, 1 -> 1/2 * 1 + 1/2 * 2/3.
    assert ap.average_precision(tp, scores, 2) == pytest.approx(0.5 + 1 / 3)
    # three ground truths: recall 1/3, 1/3, 2/3 -> 1/3 * 1 + 1/3 * 2/3.
    assert ap.average_precision(tp, scores, 3) == pytest.approx(1 / 3 + 2 / 9)
    # scores decide the rank, not the input order
    assert ap.average_precision(tp[::-1], scores[::-1], 2) == pytest.approx(0.5 + 1 / 3)
    assert ap.average_precision(np.zeros(0, bool), np.zeros(0), 4) == 0.0
    assert np.isnan(ap.average_precision(tp, scores, 0))


def test_matching_takes_best_unmatched_ground_truth_above_threshold():
    thresholds = np.array([0.5, 0.7])
    # pred 0 (highest score) prefers gt 1; pred 1 then falls back to gt 0 where it clears the threshold.
    pred_match, gt_match = ap.match_by_overlap(np.array([[0.6, 0.8], [0.75, 0.9]]), thresholds)
    np.testing.assert_array_equal(pred_match, [[1, 0], [1, 0]])
    np.testing.assert_array_equal(gt_match, [[1, 0], [1, 0]])
    # a higher-scored poor duplicate takes the GT at loose thresholds only
    pred_match, _ = ap.match_by_overlap(np.array([[0.6], [0.95]]), thresholds)
    np.testing.assert_array_equal(pred_match, [[0, -1], [-1, 0]])
    # NOCS needs IoU strictly above the threshold
    pred_match, _ = ap.match_by_overlap(np.array([[0.5]]), np.array([0.5]))
    assert pred_match[0, 0] == -1


def test_duplicates_give_one_true_and_one_false_positive():
    g = gt_box("camera", random_rotation(10), (0.05, 0, 0.9))
    result = evaluate([[g]], [[pred_from(g, 0.9), pred_from(g, 0.8)]])
    assert result.num_predictions["camera"] == 2
    # ranked TP then FP: precision 1 at recall 1 -> AP 1 on every IoU threshold below 1
    np.testing.assert_allclose(result.iou_aps["camera"][:100], 1.0)
    assert result.iou_aps["camera"][100] == 0.0  # IoU 1 is not strictly above 1 (NOCS)


def test_poor_duplicate_ranked_first_costs_precision_at_strict_thresholds():
    # A cube of side 0.1 m and a copy shifted by d along its x axis: IoU = (1 - d/a) / (1 + d/a) = 0.3.
    a, iou = 0.1, 0.3
    d = a * (1 - iou) / (1 + iou)  # 5.38 cm
    g = gt_box("camera", t=(0, 0, 1), scale=a * np.sqrt(3), size=(1, 1, 1))
    poor = pred_from(g, 0.9, t=(d, 0, 1))
    good = pred_from(g, 0.8)
    r = evaluate([[g]], [[poor, good]])
    assert iou_3d(poor, g, False) == pytest.approx(iou)
    assert r.iou_ap("camera", 0.25) == pytest.approx(1.0)  # poor takes the GT: TP then FP
    assert r.iou_ap("camera", 0.50) == pytest.approx(0.5)  # poor is FP, good TP: precision 1/2 at recall 1
    # Pose: only pairs matched at IoU 0.1 enter (NOCS use_matches_for_pose): the poor one, 5.38 cm off.
    assert r.num_pose_ground_truth["camera"] == 1
    assert r.pose_ap("camera", 5, 5) == 0.0 and r.pose_ap("camera", 10, 10) == pytest.approx(1.0)


def test_missed_instances_lower_recall():
    g1 = gt_box("laptop", random_rotation(11), (-0.2, 0, 1))
    g2 = gt_box("laptop", random_rotation(12), (0.2, 0, 1))
    r = evaluate([[g1, g2]], [[pred_from(g1)]])
    np.testing.assert_allclose(r.iou_aps["laptop"][:100], 0.5)
    # NOCS pose AP counts only the ground truths matched at IoU 0.1: the missed one is not in it.
    assert r.num_pose_ground_truth["laptop"] == 1
    assert r.headline()["laptop"]["5deg2cm"] == pytest.approx(100.0)


def test_class_confusion_is_a_false_positive_and_unmatched_class_is_excluded():
    bottle = gt_box("bottle", t=(0, 0, 1), sym=True)
    r = evaluate([[bottle]], [[pred_from(bottle, category="can")]])
    assert r.categories == ("bottle",) and r.unscored_categories == ("can",)
    assert r.iou_ap("bottle", 0.25) == 0.0 and r.iou_ap("mean", 0.25) == 0.0
    assert set(r.headline()) == {"bottle", "mean"}
    # With a can in another image, the confused prediction (score 0.9) is a can false positive.
    can = gt_box("can", t=(0.1, 0, 0.8), sym=True)
    r = evaluate([[bottle], [can]], [[pred_from(bottle, 0.9, category="can")], [pred_from(can, 0.8)]])
    assert r.iou_ap("can", 0.5) == pytest.approx(0.5)
    assert r.iou_ap("mean", 0.5) == pytest.approx(0.25)  # (bottle 0 + can 0.5) / 2


def _scene_set(seed=0, views=12):
    """Random views of all categories; mugs with and without a visible handle."""
    rng = np.random.default_rng(seed)
    symmetric = {c: c in Y_SYMMETRIC_CATEGORIES for c in ap.NOCS_CATEGORIES if c != "mug"}
    out = []
    for v in range(views):
        view = []
        for k, c in enumerate(ap.NOCS_CATEGORIES):
            size = rng.uniform(0.3, 1.0, 3)
            sym = symmetric.get(c, bool(v % 2))
            view.append(gt_box(c, random_rotation(100 * v + k), (0.25 * k - 0.6, rng.uniform(-0.1, 0.1), 1.2),
                               rng.uniform(0.1, 0.3), size, sym))
        out.append(view)
    return out


def test_perfect_predictor_scores_100_on_every_threshold():
    truth = _scene_set()
    for view in truth[::2]:  # as stored on disk: float32 poses
        for g in view:
            g.rotation, g.translation, g.size = (x.astype(np.float32) for x in (g.rotation, g.translation, g.size))
    preds = [[InstanceEstimate(k, g.category, g.rotation, g.translation, g.scale, g.size, np.zeros((1, 3)), 0.5)
              for k, g in enumerate(view)] for view in truth]
    r = evaluate(truth, preds)
    assert r.categories == ap.NOCS_CATEGORIES
    for table in (r.iou_aps, r.legacy_iou_aps):
        for c in r.categories:
            np.testing.assert_allclose(table[c][:100], 1.0)  # every threshold < 1
    for c in r.categories:
        np.testing.assert_allclose(r.pose_aps[c][1:, 1:], 1.0)  # every threshold > 0
    for row in r.headline().values():
        for key, value in row.items():
            assert value == pytest.approx(100.0), key


def test_perturbed_prediction_lands_in_the_expected_buckets():
    # 3° about the object's x axis and 1.5 cm: inside 5°2cm, outside 2° and 1 cm.
    truth = [[gt_box("camera", random_rotation(20), (0.0, 0.05, 0.9))], [gt_box("laptop", random_rotation(21))]]
    preds = [[pred_from(g, R=g.rotation @ rot([1, 0, 0], 3.0), t=g.translation + [0.015, 0, 0])] for [g] in truth]
    r = evaluate(truth, preds)
    h = r.headline()["mean"]
    for key in ("5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm", "10deg10cm", "iou25", "iou50"):
        assert h[key] == pytest.approx(100.0), key
    assert r.pose_ap("mean", 4, 2) == pytest.approx(1.0)
    assert r.pose_ap("mean", 2, ap.ANY_CM) == 0.0  # 3° > 2°
    assert r.pose_ap("mean", ap.ANY_DEGREES, 1) == 0.0  # 1.5 cm > 1 cm
    assert r.pose_ap("mean", 60, 1) == 0.0
    assert r.pose_ap("mean", ap.ANY_DEGREES, 2) == pytest.approx(1.0)


def test_mug_turned_about_y_counts_only_when_its_handle_is_hidden():
    turned = rotation_about_y(np.radians(90))
    for visible, expected in ((False, 100.0), (True, 0.0)):
        g = mug_truth(handle_visible=visible)
        p = InstanceEstimate(1, "mug", g.rotation @ turned, g.translation, g.scale, g.size, np.zeros((1, 3)))
        h = evaluate([[g]], [[p]]).headline()["mug"]
        assert h["10deg10cm"] == pytest.approx(expected)
        # the exact IoU forgives the turn only for the symmetric (hidden-handle) mug
        assert (h["iou75"] == pytest.approx(100.0)) == (not visible)


def test_headline_picks_the_grid_points_and_curves_have_the_grid_shapes():
    truth = _scene_set(seed=1, views=4)
    rng = np.random.default_rng(1)
    preds = [[pred_from(g, rng.uniform(), R=g.rotation @ rot(rng.normal(size=3), 8),
                        t=g.translation + rng.normal(0, 0.02, 3)) for g in view] for view in truth]
    r = evaluate(truth, preds)
    h = r.headline()
    for c in r.categories:
        assert h[c]["iou25"] == pytest.approx(100 * r.iou_aps[c][25])
        assert h[c]["legacy_iou50"] == pytest.approx(100 * r.legacy_iou_aps[c][50])
        assert h[c]["10deg5cm"] == pytest.approx(100 * r.pose_aps[c][10, 5])
    assert h["mean"]["iou50"] == pytest.approx(100 * np.mean([r.iou_aps[c][50] for c in r.categories]))
    thresholds, curves = r.curves()
    assert thresholds["iou"].shape == (101,) and thresholds["rotation"].shape == (61,)
    assert thresholds["translation"].shape == (11,)
    assert set(curves) == set(r.categories) | {"mean"}
    assert curves["mean"]["rotation"].shape == (61,) and curves["mean"]["translation"].shape == (11,)


def test_evaluate_rejects_mismatched_image_counts():
    with pytest.raises(ValueError, match="2 images"):
        evaluate([[], []], [[]])
