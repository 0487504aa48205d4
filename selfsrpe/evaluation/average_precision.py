"""Mean average precision of category-level pose and size, following the NOCS evaluation.

Reproduces, with our data structures, hughw19/NOCS_CVPR2019 ``utils.py`` ``compute_degree_cm_mAP``
(``compute_3d_matches``, ``compute_RT_overlaps``, ``compute_match_from_degree_cm``,
``compute_ap_from_matches_scores``) as run by SPD (mentian/object-deformnet ``evaluate.py``:
``compute_mAP(..., iou_pose_thres=0.1, use_matches_for_pose=True)``, "to be consistent with NOCS"),
under two protocols (:data:`PROTOCOLS`, README "Evaluation" gives the measured differences):

- ``corrected`` (default): the 3D IoU is the exact IoU of the oriented boxes
  (:func:`selfsrpe.evaluation.box_iou.iou_3d`), for the IoU APs and the pose pre-match; ties in
  score keep the input order (stable); float64 throughout; categories without ground truth are
  not scored. The legacy NOCS IoU's APs are reported beside it, labelled ``legacy_iou*``.
- ``nocs``: the reference code number for number (golden tests: tests/selfsrpe/test_nocs_reference.py):
  legacy NOCS IoU (:mod:`selfsrpe.evaluation.legacy_nocs_iou`) for the IoU APs and the pre-match,
  stored and compared in float32; ``np.argsort(scores)[::-1]`` tie order (NumPy-build dependent);
  float32 recall; SPD's clipped-arccos rotation errors and per-pair translation norms; all six NOCS
  categories scored, 0 without ground truth and predictions, NaN with predictions only.

Protocol, per image (view) and per category:

1. **3D IoU matching** (``compute_3d_matches``). Predictions are sorted by descending score. For
   each IoU threshold, each prediction in turn takes, among the ground truths sorted by descending
   IoU, the first one not yet matched whose IoU is strictly greater than the threshold
   (NOCS: ``if iou < thres: break`` ... ``if iou > thres: match``); otherwise it is a false positive.
   Each ground truth is matched at most once; a duplicate is a false positive.
2. **Pose matching** (``use_matches_for_pose=True``, ``iou_pose_thres=0.1``). Only the predictions and
   the ground truths that were matched at IoU threshold 0.1 enter; unmatched ones are neither false
   positives nor misses of the pose AP. Between those, rotation errors (symmetry-aware, degrees) and
   translation errors (cm) are computed for *all* pairs; for each (degree, cm) threshold pair each
   prediction in score order takes, among the ground truths sorted by ascending (degrees + cm), the
   first unmatched one with rotation error <= the degree threshold and translation error <= the cm
   threshold (NOCS ``compute_match_from_degree_cm``).
3. **AP** (``compute_ap_from_matches_scores``, the VOC "all points" rule). All predictions of a class
   over all images are sorted by descending score; precision and recall are accumulated, padded
   with precision 0 at recall 0 and at recall 1, precision is made monotonically non-increasing
   from the right, and AP = sum over recall steps of (recall step) x (precision there).
   Denominator: the number of ground truths of the class (for pose: those matched at IoU 0.1).

Conventions for edge cases of the corrected protocol (the nocs protocol does what the references
do: 0 or NaN): a category with no ground truth in the whole set is not scored and is excluded from
the mean; a category with ground truth but no prediction has AP 0; a category with ground truth but
none matched at IoU 0.1 has pose AP 0. The mean is over the scored categories. Ties in score keep
the input order (stable sort): within an image the estimator's order, over the set earlier images
first.

Thresholds (SPD/NOCS): IoU ``k / 100`` for k = 0..100 (exact decimal grid points, so 0.25 is the
double nearest 0.25); rotation 0..60° in 1° steps and translation 0..10 cm in 1 cm steps, each
followed, as in NOCS, by an "any" value (360° / 100 cm).
"""

from __future__ import annotations

import dataclasses
from typing import Protocol, Sequence

import numpy as np

from simgen import CATEGORIES
from selfsrpe.evaluation.box_iou import SYMMETRY_ROTATIONS, iou_3d_pairs
from selfsrpe.evaluation.boxes import BoxArrays
from selfsrpe.evaluation.errors import (rotation_errors_deg, rotation_errors_deg_reference, translation_errors_cm,
                                       translation_errors_cm_reference)
from selfsrpe.evaluation.legacy_nocs_iou import iou_3d_legacy_nocs_pairs

NOCS_CATEGORIES = CATEGORIES  # the six NOCS categories, defined once in simgen

#: IoU thresholds k / 100, k = 0..100 (each the double nearest its decimal value).
IOU_THRESHOLDS = np.arange(101) / 100.0
#: Rotation thresholds in degrees (without the appended "any" = 360).
DEGREE_THRESHOLDS = np.arange(61, dtype=np.float64)
#: Translation thresholds in cm (without the appended "any" = 100).
SHIFT_THRESHOLDS_CM = np.arange(11, dtype=np.float64)
ANY_DEGREES, ANY_CM = 360.0, 100.0
#: IoU above which a prediction/ground truth pair enters the pose matching (NOCS ``iou_pose_thres``).
POSE_PREMATCH_IOU = 0.1

#: ``corrected``: exact IoU, stable ties (the default); ``nocs``: the reference implementations
#: number for number, for comparison with published tables (see the module docstring).
PROTOCOLS = ("corrected", "nocs")

HEADLINE_IOU = {"iou25": 0.25, "iou50": 0.50, "iou75": 0.75}
HEADLINE_POSE = {"5deg2cm": (5, 2), "5deg5cm": (5, 5), "10deg2cm": (10, 2), "10deg5cm": (10, 5),
                 "10deg10cm": (10, 10)}
HEADLINE_KEYS = tuple(HEADLINE_IOU) + tuple(HEADLINE_POSE)


class GroundTruthLike(Protocol):
    """What the evaluation reads of a ground-truth instance (``InstanceGroundTruth`` fits)."""

    category: str
    rotation: np.ndarray  # (3, 3) NOCS -> camera
    translation: np.ndarray  # (3,) metres
    scale: float  # bounding-box diagonal, metres
    size: np.ndarray  # (3,) NOCS extents
    symmetric_about_y: bool


class PredictionLike(Protocol):
    """What the evaluation reads of a prediction (``InstanceEstimate`` fits)."""

    category: str
    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    size: np.ndarray
    score: float


@dataclasses.dataclass
class GroundTruthBox:
    """A minimal ground-truth instance (camera frame, metres); see :class:`GroundTruthLike`."""

    category: str
    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    size: np.ndarray
    symmetric_about_y: bool = False


@dataclasses.dataclass
class PredictedBox:
    """A minimal prediction (camera frame, metres); see :class:`PredictionLike`."""

    category: str
    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    size: np.ndarray
    score: float = 1.0


def threshold_index(grid: np.ndarray, value: float) -> int:
    """Index of ``value`` in a threshold grid, tolerant to float round-off (|diff| <= 1e-9).

    Raises:
        ValueError: naming the value and the grid when it is not a grid point.
    """
    grid = np.asarray(grid, dtype=np.float64)
    i = int(np.argmin(np.abs(grid - value)))
    if abs(grid[i] - value) > 1e-9:
        raise ValueError(f"threshold {value} is not on the grid {grid.tolist()}")
    return i


# ---------------------------------------------------------------------------------------------
# Matching
# ---------------------------------------------------------------------------------------------

def descending_order(values: np.ndarray, ties: str = "stable") -> np.ndarray:
    """Indices of ``values`` from the largest to the smallest.

    ``ties="stable"`` (the corrected protocol): equal values keep their input order.
    ``ties="reference"`` (the nocs protocol): NOCS/SPD's own ``np.argsort(values)[::-1]``, the
    reversal of NumPy's default (unstable) sort, whose order of equal values depends on the NumPy
    build and CPU dispatch (see the nocs_reference fixtures' README, point 2).
    """
    values = np.asarray(values)
    if ties == "reference":
        return np.argsort(values)[::-1]
    if ties != "stable":
        raise ValueError(f"ties must be 'stable' or 'reference', got {ties!r}")
    return np.argsort(-values.astype(np.float64), kind="stable")


def match_by_overlap(overlaps: np.ndarray, thresholds: np.ndarray, ties: str = "stable",
                     float32: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Greedy NOCS matching on 3D IoU, for all thresholds at once.

    Args:
        overlaps: (P, G) IoUs of one image and one category, predictions in descending score order.
        thresholds: (T,) IoU thresholds; a match needs IoU strictly greater than the threshold.
        ties: order of ground truths with equal IoU (:func:`descending_order`; "stable" visits the
            later index first, as the reversal of a stable ascending sort).
        float32: store the IoUs and compare them with the thresholds in float32, as the references
            do (``overlaps = np.zeros(..., dtype=np.float32)``; NumPy 2 casts a Python-float
            threshold to float32): an IoU within half a float32 step above 0.5 does not pass 0.5.

    Returns:
        pred_match (T, P) and gt_match (T, G): index of the matched partner, -1 when unmatched.
    """
    dtype = np.float32 if float32 else np.float64
    overlaps = np.asarray(overlaps, dtype=np.float64).astype(dtype)
    thresholds = np.asarray(thresholds, dtype=np.float64).astype(dtype)
    P, G = overlaps.shape
    pred_match = -np.ones((len(thresholds), P), dtype=np.int64)
    gt_match = -np.ones((len(thresholds), G), dtype=np.int64)
    lowest = thresholds.min(initial=np.inf)
    for i in range(P):
        order = (np.argsort(overlaps[i])[::-1] if ties == "reference"
                 else np.argsort(overlaps[i], kind="stable")[::-1])  # best IoU first (NOCS order)
        for j in order:
            if overlaps[i, j] <= lowest:
                break  # no threshold can be passed by this or any later ground truth
            take = (pred_match[:, i] < 0) & (gt_match[:, j] < 0) & (overlaps[i, j] > thresholds)
            pred_match[take, i] = j
            gt_match[take, j] = i
    return pred_match, gt_match


def match_by_pose_error(rotation_deg: np.ndarray, translation_cm: np.ndarray, degree_thresholds: np.ndarray,
                        shift_thresholds_cm: np.ndarray, ties: str = "stable") -> tuple[np.ndarray, np.ndarray]:
    """Greedy NOCS matching on pose error, for all (degree, cm) threshold pairs at once.

    Args:
        rotation_deg, translation_cm: (P, G) errors of one image and one category, predictions in
            descending score order.
        degree_thresholds (D,), shift_thresholds_cm (S,): a pair matches when rotation error <= the
            degree threshold and translation error <= the cm threshold. Candidates are tried in
            ascending (degrees + cm).
        ties: equal sums in index order ("stable") or NumPy's default sort ("reference", NOCS
            ``np.argsort(sum_degree_shift)``).

    Returns:
        pred_match (D, S, P) and gt_match (D, S, G): partner index or -1.
    """
    rot = np.asarray(rotation_deg, dtype=np.float64)
    shift = np.asarray(translation_cm, dtype=np.float64)
    deg = np.asarray(degree_thresholds, dtype=np.float64)[:, None]
    cm = np.asarray(shift_thresholds_cm, dtype=np.float64)[None, :]
    P, G = rot.shape
    pred_match = -np.ones((deg.shape[0], cm.shape[1], P), dtype=np.int64)
    gt_match = -np.ones((deg.shape[0], cm.shape[1], G), dtype=np.int64)
    for i in range(P):
        total = rot[i] + shift[i]
        for j in (np.argsort(total) if ties == "reference" else np.argsort(total, kind="stable")):
            take = (pred_match[..., i] < 0) & (gt_match[..., j] < 0) & (rot[i, j] <= deg) & (shift[i, j] <= cm)
            pred_match[take, i] = j
            gt_match[take, j] = i
    return pred_match, gt_match


def average_precision(is_true_positive: np.ndarray, scores: np.ndarray, num_ground_truth: int,
                      ties: str = "stable") -> np.ndarray:
    """NOCS ``compute_ap_from_matches_scores``, vectorised over leading threshold axes.

    Args:
        is_true_positive: (..., N) bool, one column per prediction of the class (all images).
        scores: (N,) confidences; ranked descending, ties by :func:`descending_order`.
        num_ground_truth: ground truths of the class (the recall denominator).
        ties: "stable" (corrected protocol) or "reference" (nocs protocol: also the references'
            float32 recall, ``cumsum(...).astype(np.float32) / len(gt_match)``, and their values
            without ground truth: 0 without predictions, NaN with some).

    Returns:
        (...) AP in [0, 1]. Without ground truth: NaN ("stable"), or as the references
        ("reference"); 0 where there are no predictions.
    """
    tp = np.asarray(is_true_positive, dtype=bool)
    lead = tp.shape[:-1]
    n = tp.shape[-1]
    reference = ties == "reference"
    if num_ground_truth <= 0:
        return np.zeros(lead) if (reference and n == 0) else np.full(lead, np.nan)
    if n == 0:
        return np.zeros(lead)
    order = descending_order(scores, ties)
    hits = np.cumsum(tp[..., order], axis=-1)
    precision = hits / np.arange(1, n + 1)
    recall = (hits.astype(np.float32) / np.float32(num_ground_truth)).astype(np.float64) if reference \
        else hits / float(num_ground_truth)
    zeros, ones = np.zeros(lead + (1,)), np.ones(lead + (1,))
    precision = np.concatenate([zeros, precision, zeros], axis=-1)
    recall = np.concatenate([zeros, recall, ones], axis=-1)
    precision = np.flip(np.maximum.accumulate(np.flip(precision, axis=-1), axis=-1), axis=-1)
    # NOCS sums only where recall changes; elsewhere the recall step is exactly 0.
    return np.sum(np.diff(recall, axis=-1) * precision[..., 1:], axis=-1)


# ---------------------------------------------------------------------------------------------
# Evaluation
# ---------------------------------------------------------------------------------------------

@dataclasses.dataclass
class _CategoryTally:
    """Per-category match flags and scores gathered over images."""

    iou_tp: list = dataclasses.field(default_factory=list)  # (T, n) per image
    legacy_tp: list = dataclasses.field(default_factory=list)
    scores: list = dataclasses.field(default_factory=list)  # (n,)
    num_gt: int = 0
    pose_tp: list = dataclasses.field(default_factory=list)  # (D, S, n')
    pose_scores: list = dataclasses.field(default_factory=list)
    pose_num_gt: int = 0

    @staticmethod
    def _stack(parts: list, shape: tuple[int, ...], dtype) -> np.ndarray:
        return np.concatenate(parts, axis=-1) if parts else np.zeros(shape + (0,), dtype=dtype)


@dataclasses.dataclass
class AveragePrecisionResult:
    """APs per scored category and their means, as fractions in [0, 1] (``headline`` gives %).

    Attributes:
        categories: scored categories (those with at least one ground truth), in report order.
        unscored_categories: categories that had predictions but no ground truth (excluded).
        iou_thresholds: (T,) IoU grid; degree_thresholds (D,) and shift_thresholds_cm (S,) end with
            the "any" values 360° / 100 cm.
        iou_aps / legacy_iou_aps: category -> (T,) AP with the exact / the legacy NOCS IoU.
        pose_aps: category -> (D, S) AP, ``pose_aps[c][deg_index][cm_index]``.
        mean_iou_ap, mean_legacy_iou_ap (T,), mean_pose_ap (D, S): means over ``categories``.
        num_ground_truth, num_predictions: per category; num_pose_ground_truth: ground truths
            matched at the pose pre-match IoU (the pose-AP recall denominator).
        protocol: "corrected" or "nocs" (:data:`PROTOCOLS`). Under "nocs" ``categories`` are all six
            NOCS categories, and ``iou_aps`` are the legacy-IoU APs (``legacy_iou_aps`` the same).
    """

    categories: tuple[str, ...]
    unscored_categories: tuple[str, ...]
    iou_thresholds: np.ndarray
    degree_thresholds: np.ndarray
    shift_thresholds_cm: np.ndarray
    iou_aps: dict[str, np.ndarray]
    legacy_iou_aps: dict[str, np.ndarray]
    pose_aps: dict[str, np.ndarray]
    mean_iou_ap: np.ndarray
    mean_legacy_iou_ap: np.ndarray
    mean_pose_ap: np.ndarray
    num_ground_truth: dict[str, int]
    num_predictions: dict[str, int]
    num_pose_ground_truth: dict[str, int]
    iou_pose_threshold: float = POSE_PREMATCH_IOU
    protocol: str = "corrected"

    def _iou_row(self, category: str, legacy: bool = False) -> np.ndarray:
        if category == "mean":
            return self.mean_legacy_iou_ap if legacy else self.mean_iou_ap
        return (self.legacy_iou_aps if legacy else self.iou_aps)[category]

    def _pose_table(self, category: str) -> np.ndarray:
        return self.mean_pose_ap if category == "mean" else self.pose_aps[category]

    def iou_ap(self, category: str, threshold: float, legacy: bool = False) -> float:
        """AP in [0, 1] of ``category`` (or "mean") at an IoU threshold on the grid."""
        return float(self._iou_row(category, legacy)[threshold_index(self.iou_thresholds, threshold)])

    def pose_ap(self, category: str, degrees: float, cm: float) -> float:
        """AP in [0, 1] of ``category`` (or "mean") at a (degrees, cm) threshold pair on the grids."""
        d = threshold_index(self.degree_thresholds, degrees)
        s = threshold_index(self.shift_thresholds_cm, cm)
        return float(self._pose_table(category)[d, s])

    def headline(self) -> dict[str, dict[str, float]]:
        """{category or "mean": {key: AP in percent}} for the scored categories and their mean.

        Keys: ``iou25 iou50 iou75 5deg2cm 5deg5cm 10deg2cm 10deg5cm 10deg10cm`` and
        ``legacy_iou25 legacy_iou50 legacy_iou75`` (legacy NOCS IoU, for published tables only).
        """
        out = {}
        for name in (*self.categories, "mean"):
            row = {key: 100.0 * self.iou_ap(name, thr) for key, thr in HEADLINE_IOU.items()}
            row.update({key: 100.0 * self.pose_ap(name, d, cm) for key, (d, cm) in HEADLINE_POSE.items()})
            row.update({f"legacy_{key}": 100.0 * self.iou_ap(name, thr, legacy=True)
                        for key, thr in HEADLINE_IOU.items()})
            out[name] = row
        return out

    def curves(self) -> tuple[dict[str, np.ndarray], dict[str, dict[str, np.ndarray]]]:
        """AP curves in percent, as the NOCS plots: against IoU; against rotation at any translation;
        against translation at any rotation (the "any" grid points themselves left out).

        Returns:
            thresholds {"iou": (T,), "rotation": (D-1,) degrees, "translation": (S-1,) cm} and
            curves {category or "mean": {same keys: AP %}}.
        """
        thresholds = {"iou": self.iou_thresholds, "rotation": self.degree_thresholds[:-1],
                      "translation": self.shift_thresholds_cm[:-1]}
        curves = {}
        for name in (*self.categories, "mean"):
            table = self._pose_table(name)
            curves[name] = {"iou": 100.0 * self._iou_row(name), "rotation": 100.0 * table[:-1, -1],
                            "translation": 100.0 * table[-1, :-1]}
        return thresholds, curves


@dataclasses.dataclass
class _Group:
    """One image and one category: indices into the stacked predictions / ground truths."""

    category: str
    preds: np.ndarray  # (P,) global prediction indices, descending score
    gts: np.ndarray  # (G,) global ground-truth indices
    pairs: slice  # this group's P x G block (row-major) in the stacked pair arrays


def _tally_group(tally: _CategoryTally, iou: np.ndarray, legacy: np.ndarray, scores: np.ndarray, sym: np.ndarray,
                 pred_boxes: BoxArrays, gt_boxes: BoxArrays, iou_thresholds: np.ndarray,
                 degree_thresholds: np.ndarray, shift_thresholds_cm: np.ndarray, prematch_index: int,
                 prematch_with_legacy_iou: bool, protocol: str = "corrected") -> None:
    """Match one image's predictions (descending score) and ground truths of one category.

    Args:
        iou, legacy: (P, G) exact and legacy IoUs; scores (P,); sym (G,) ground-truth symmetry.
        pred_boxes, gt_boxes: the P predictions and G ground truths.
        protocol: "corrected" or "nocs" (see :data:`PROTOCOLS`); "nocs" ignores ``iou`` and
            ``prematch_with_legacy_iou`` (it always uses the legacy IoU).
    """
    nocs = protocol == "nocs"
    ties = "reference" if nocs else "stable"
    if nocs:
        pred_match, gt_match = match_by_overlap(legacy, iou_thresholds, ties, float32=True)
        legacy_pred_match, legacy_gt_match = pred_match, gt_match
    else:
        pred_match, gt_match = match_by_overlap(iou, iou_thresholds)
        legacy_pred_match, legacy_gt_match = match_by_overlap(legacy, iou_thresholds)
    tally.iou_tp.append(pred_match >= 0)
    tally.legacy_tp.append(legacy_pred_match >= 0)
    tally.scores.append(scores)
    tally.num_gt += len(gt_boxes)

    use_legacy = nocs or prematch_with_legacy_iou
    pre_pred, pre_gt = (legacy_pred_match, legacy_gt_match) if use_legacy else (pred_match, gt_match)
    keep_p = pre_pred[prematch_index] >= 0
    keep_g = pre_gt[prematch_index] >= 0
    if nocs:
        rot = rotation_errors_deg_reference(pred_boxes.rotation[keep_p], gt_boxes.rotation[keep_g], sym[keep_g])
        shift = translation_errors_cm_reference(pred_boxes.translation[keep_p], gt_boxes.translation[keep_g])
    else:
        rot = rotation_errors_deg(pred_boxes.rotation[keep_p], gt_boxes.rotation[keep_g], sym[keep_g])
        shift = translation_errors_cm(pred_boxes.translation[keep_p], gt_boxes.translation[keep_g])
    pose_pred_match, _ = match_by_pose_error(rot, shift, degree_thresholds, shift_thresholds_cm, ties)
    tally.pose_tp.append(pose_pred_match >= 0)
    tally.pose_scores.append(scores[keep_p])
    tally.pose_num_gt += int(keep_g.sum())


def _stack_by_image_and_category(ground_truth, predictions, categories, ties: str = "stable"):
    """Stack all predictions and ground truths once, grouped per image and category.

    Returns:
        pred_boxes, gt_boxes (:class:`BoxArrays`; predictions in descending score within a group),
        scores (N_pred,), sym (N_gt,) ground-truth symmetry, groups (list of :class:`_Group`), and
        pair_pred, pair_gt: for every group its P x G (prediction, ground truth) pairs, row-major.
    """
    all_preds, all_gts, all_scores, groups = [], [], [], []
    pair_pred, pair_gt, n_pairs = [np.zeros(0, dtype=np.int64)], [np.zeros(0, dtype=np.int64)], 0
    for gts, preds in zip(ground_truth, predictions):
        for c in categories:
            g = [x for x in gts if x.category == c]
            p = [x for x in preds if x.category == c]
            if not (g or p):
                continue  # (the references skip such a group too: it contributes nothing)
            scores = np.array([float(x.score) for x in p], dtype=np.float64)
            order = descending_order(scores, ties)  # NOCS: predictions by descending score
            p_idx = len(all_preds) + np.arange(len(p))
            g_idx = len(all_gts) + np.arange(len(g))
            all_preds += [p[i] for i in order]
            all_scores.append(scores[order])
            all_gts += g
            i, j = np.meshgrid(p_idx, g_idx, indexing="ij")
            pair_pred.append(i.ravel())
            pair_gt.append(j.ravel())
            groups.append(_Group(c, p_idx, g_idx, slice(n_pairs, n_pairs + i.size)))
            n_pairs += i.size
    scores = np.concatenate([np.zeros(0)] + all_scores)
    sym = np.array([bool(x.symmetric_about_y) for x in all_gts], dtype=bool)
    return (BoxArrays.stack(all_preds), BoxArrays.stack(all_gts), scores, sym, groups, np.concatenate(pair_pred),
            np.concatenate(pair_gt))


def evaluate(ground_truth: Sequence[Sequence[GroundTruthLike]], predictions: Sequence[Sequence[PredictionLike]],
             categories: Sequence[str] | None = None, iou_thresholds: np.ndarray = IOU_THRESHOLDS,
             degree_thresholds: np.ndarray = DEGREE_THRESHOLDS, shift_thresholds_cm: np.ndarray = SHIFT_THRESHOLDS_CM,
             iou_pose_threshold: float = POSE_PREMATCH_IOU, symmetry_rotations: int = SYMMETRY_ROTATIONS,
             prematch_with_legacy_iou: bool = False, protocol: str = "corrected") -> AveragePrecisionResult:
    """Mean average precision over images, NOCS protocol (see the module docstring).

    Args:
        ground_truth: per image (view), its ground-truth instances — only the observed ones — with
            ``category rotation translation scale size symmetric_about_y`` (``InstanceGroundTruth``).
        predictions: per image, the predictions, with ``category rotation translation scale size
            score`` (``InstanceEstimate``). Same length as ``ground_truth``.
        categories: categories to evaluate (default: the six NOCS categories, then any other
            category present in the data); predictions of other categories are ignored.
        iou_thresholds: (T,) IoU grid; must contain ``iou_pose_threshold``.
        degree_thresholds, shift_thresholds_cm: rotation (°) and translation (cm) grids; the "any"
            values 360° and 100 cm are appended, as NOCS does.
        iou_pose_threshold: IoU of the pose pre-match (NOCS ``iou_pose_thres`` = 0.1).
        symmetry_rotations: turns of the half-turn grid of the exact IoU for y-symmetric objects.
        prematch_with_legacy_iou: (corrected protocol only) pre-match for pose with the legacy IoU
            instead of the exact one; the nocs protocol always does.
        protocol: "corrected" (default: exact IoU, stable ties, categories without ground truth
            left out of the mean) or "nocs" (the reference implementations number for number:
            legacy IoU for the IoU APs and the pre-match, their tie order, float32 IoU storage,
            float32 recall, all six NOCS categories in the mean with 0 / NaN where a category has
            no ground truth). See the module docstring and README "Evaluation".

    Returns:
        :class:`AveragePrecisionResult`.
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")
    nocs = protocol == "nocs"
    if len(ground_truth) != len(predictions):
        raise ValueError(f"ground_truth has {len(ground_truth)} images but predictions has {len(predictions)}; "
                         "give one (possibly empty) list per image to both")
    iou_thresholds = np.asarray(iou_thresholds, dtype=np.float64)
    degree_thresholds = np.append(np.asarray(degree_thresholds, dtype=np.float64), ANY_DEGREES)
    shift_thresholds_cm = np.append(np.asarray(shift_thresholds_cm, dtype=np.float64), ANY_CM)
    prematch_index = threshold_index(iou_thresholds, iou_pose_threshold)
    if categories is None:
        seen = {x.category for views in (ground_truth, predictions) for view in views for x in view}
        categories = (list(NOCS_CATEGORIES) if nocs else
                      [c for c in NOCS_CATEGORIES if c in seen] + sorted(seen - set(NOCS_CATEGORIES)))
    categories = list(dict.fromkeys(str(c) for c in categories))

    pred_boxes, gt_boxes, scores, sym, groups, pair_pred, pair_gt = _stack_by_image_and_category(
        ground_truth, predictions, categories, "reference" if nocs else "stable")
    # All IoUs of the data set in one vectorised pass (the nocs protocol needs only the legacy one).
    pair_iou = (np.zeros(len(pair_pred)) if nocs else
                iou_3d_pairs(pred_boxes.take(pair_pred), gt_boxes.take(pair_gt), sym[pair_gt], symmetry_rotations))
    pair_legacy = iou_3d_legacy_nocs_pairs(pred_boxes.take(pair_pred), gt_boxes.take(pair_gt), sym[pair_gt])
    # Greedy matching per image and category.
    tallies = {c: _CategoryTally() for c in categories}
    num_predictions = dict.fromkeys(categories, 0)
    for grp in groups:
        shape = (len(grp.preds), len(grp.gts))
        num_predictions[grp.category] += shape[0]
        _tally_group(tallies[grp.category], pair_iou[grp.pairs].reshape(shape), pair_legacy[grp.pairs].reshape(shape),
                     scores[grp.preds], sym[grp.gts], pred_boxes.take(grp.preds), gt_boxes.take(grp.gts),
                     iou_thresholds, degree_thresholds, shift_thresholds_cm, prematch_index, prematch_with_legacy_iou,
                     protocol)

    T, D, S = len(iou_thresholds), len(degree_thresholds), len(shift_thresholds_cm)
    # corrected: a category without ground truth is not scored; nocs: every category is a row.
    scored = list(categories) if nocs else [c for c in categories if tallies[c].num_gt > 0]
    ties = "reference" if nocs else "stable"
    iou_aps, legacy_aps, pose_aps = {}, {}, {}
    with np.errstate(divide="ignore", invalid="ignore"):
        for c in scored:
            t = tallies[c]
            scores = t._stack(t.scores, (), np.float64)
            iou_aps[c] = average_precision(t._stack(t.iou_tp, (T,), bool), scores, t.num_gt, ties)
            legacy_aps[c] = (iou_aps[c] if nocs else
                             average_precision(t._stack(t.legacy_tp, (T,), bool), scores, t.num_gt, ties))
            pose_tp = t._stack(t.pose_tp, (D, S), bool)
            pose_scores = t._stack(t.pose_scores, (), np.float64)
            pose_aps[c] = (average_precision(pose_tp, pose_scores, t.pose_num_gt, ties) if (t.pose_num_gt > 0 or nocs)
                           else np.zeros((D, S)))

    def mean(table: dict, shape: tuple[int, ...]) -> np.ndarray:
        return np.mean([table[c] for c in scored], axis=0) if scored else np.full(shape, np.nan)

    return AveragePrecisionResult(
        categories=tuple(scored),
        unscored_categories=tuple(c for c in categories if tallies[c].num_gt == 0 and num_predictions[c] > 0
                                  and c not in scored),
        iou_thresholds=iou_thresholds,
        degree_thresholds=degree_thresholds,
        shift_thresholds_cm=shift_thresholds_cm,
        iou_aps=iou_aps,
        legacy_iou_aps=legacy_aps,
        pose_aps=pose_aps,
        mean_iou_ap=mean(iou_aps, (T,)),
        mean_legacy_iou_ap=mean(legacy_aps, (T,)),
        mean_pose_ap=mean(pose_aps, (D, S)),
        num_ground_truth={c: tallies[c].num_gt for c in scored},
        num_predictions={c: num_predictions[c] for c in scored},
        num_pose_ground_truth={c: tallies[c].pose_num_gt for c in scored},
        iou_pose_threshold=float(iou_pose_threshold),
        protocol=protocol,
    )
