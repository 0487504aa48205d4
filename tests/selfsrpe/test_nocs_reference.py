"""Golden tests: the ``nocs`` protocol against numbers the reference code computed.

The fixtures (``shared/fixtures/nocs_reference/``, described by its README) hold inputs and the
outputs of NOCS ``utils.py`` and SPD ``lib/utils.py``: per-pair errors and legacy IoUs
(``pairs.json``) and whole evaluation sets with their APs (``sets.json``). Every value the
fixtures mark as platform-stable must agree: 1e-6 for APs and IoUs, 1e-5° for rotation errors,
1e-9 cm for translation errors.

What is left out, and why (the fixtures' README, "Known properties"):
- NOCS rotation errors that are ``null`` (NaN from an unclipped arccos): the nocs protocol clips as
  SPD does; they are compared with SPD's value. For the same reason the NOCS outputs of set D08
  (whose flips are NaN pose hits in NOCS only) are not a target; SPD's are.
- Entries that differ between the reference's NumPy configurations (``variants``): tie order of
  ``np.argsort`` and D09's float32-vs-float64 threshold comparison. The primary numbers (NumPy 2)
  are still demanded where all configurations agree; the others are compared and reported only.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from selfsrpe.evaluation import average_precision as ap
from selfsrpe.evaluation.average_precision import GroundTruthBox, PredictedBox, evaluate
from selfsrpe.evaluation.errors import rotation_errors_deg_reference, translation_errors_cm_reference
from selfsrpe.evaluation.legacy_nocs_iou import iou_3d_legacy_nocs


def _fixture_dir() -> Path | None:
    repo = Path(__file__).resolve().parents[2]
    for shared in (repo / ".." / "shared", repo / "shared"):
        folder = shared / "fixtures" / "nocs_reference"
        if (folder / "sets.json").is_file() and (folder / "pairs.json").is_file():
            return folder.resolve()
    return None


FIXTURES = _fixture_dir()
pytestmark = pytest.mark.skipif(FIXTURES is None, reason="shared/fixtures/nocs_reference/ not found beside the "
                                "repository (../shared) or inside it (shared/)")
SYNSETS = ["BG", "bottle", "bowl", "camera", "can", "laptop", "mug"]
ROWS = ["bottle", "bowl", "camera", "can", "laptop", "mug", "mean"]
AP_TOL, IOU_TOL, DEG_TOL, CM_TOL = 1e-6, 1e-6, 1e-5, 1e-9


def _load(name: str) -> dict:
    return json.loads((FIXTURES / name).read_text())


@pytest.fixture(scope="module")
def pairs() -> list[dict]:
    return _load("pairs.json")["pairs"]


@pytest.fixture(scope="module")
def sets() -> dict:
    return _load("sets.json")


def symmetric(class_id: int, handle_visibility: int) -> bool:
    """The references' rule: bottle, bowl, can always; mug only with its handle hidden."""
    name = SYNSETS[class_id]
    return name in ("bottle", "bowl", "can") or (name == "mug" and int(handle_visibility) == 0)


def _pose(RT) -> tuple[np.ndarray, np.ndarray, float]:
    """R, t, s from a 4x4 similarity, as the references recover them (``sR / cbrt(det(sR))``)."""
    RT = np.asarray(RT, dtype=np.float64)
    s = float(np.cbrt(np.linalg.det(RT[:3, :3])))
    return RT[:3, :3] / s, RT[:3, 3].copy(), s


def gt_box(class_id, RT, scales, handle_visibility) -> GroundTruthBox:
    R, t, s = _pose(RT)
    return GroundTruthBox(SYNSETS[int(class_id)], R, t, s, np.asarray(scales, float), symmetric(class_id, handle_visibility))


def pred_box(class_id, RT, scales, score=1.0) -> PredictedBox:
    R, t, s = _pose(RT)
    return PredictedBox(SYNSETS[int(class_id)], R, t, s, np.asarray(scales, float), float(score))


def set_inputs(entry: dict) -> tuple[list, list]:
    """Per image, ground truths and predictions in the references' input order."""
    truth, preds = [], []
    for im in entry["images"]:
        truth.append([gt_box(c, RT, sc, hv) for c, RT, sc, hv in
                      zip(im["gt_class_ids"], im["gt_RTs"], im["gt_scales"], im["gt_handle_visibility"])])
        preds.append([pred_box(c, RT, sc, score) for c, RT, sc, score in
                      zip(im["pred_class_ids"], im["pred_RTs"], im["pred_scales"], im["pred_scores"])])
    return truth, preds


def nocs_evaluate(entry: dict, grid: dict) -> ap.AveragePrecisionResult:
    truth, preds = set_inputs(entry)
    return evaluate(truth, preds, protocol="nocs", iou_thresholds=np.asarray(grid["iou_3d_thresholds"], float),
                    degree_thresholds=np.asarray(grid["degree_thresholds"], float),
                    shift_thresholds_cm=np.asarray(grid["shift_thresholds_cm"], float))


def headline_values(result: ap.AveragePrecisionResult, headline: dict) -> dict[str, dict[str, list[float]]]:
    """The fixtures' layout: iou_ap[row] = 3 values, pose_ap[row] = 5 values (grid indices)."""
    iou, pose = {}, {}
    for row in ROWS:
        iou_row = result._iou_row(row)
        table = result._pose_table(row)
        iou[row] = [float(iou_row[k]) for k in headline["iou_grid_index"]]
        pose[row] = [float(table[d, s]) for d, s in headline["pose_grid_index_[degree,shift]"]]
    return {"iou_ap": iou, "pose_ap": pose}


def stable_mask(entry: dict, reference: str, kind: str, row: str) -> np.ndarray:
    """True for each stored value that every configuration in ``variants`` agrees on."""
    primary = np.asarray(entry["outputs"][reference][kind][row], float)
    mask = np.ones(primary.shape, bool)
    for variant in entry["variants"].values():
        if variant == "same" or reference not in variant:
            continue
        mask &= np.asarray(variant[reference][kind][row], float) == primary
    return mask


def targets(entry: dict) -> list[str]:
    refs = ["spd_compute_mAP", "nocs_compute_degree_cm_mAP"]
    if entry["name"].startswith("D08"):  # NOCS's NaN pose hits (unclipped arccos) are not reproduced
        refs.remove("nocs_compute_degree_cm_mAP")
    return refs


# ---------------------------------------------------------------------------------------------
# pairs.json
# ---------------------------------------------------------------------------------------------

def test_fixture_files_are_the_described_ones(pairs, sets):
    assert len(pairs) == 638 and sets["n_sets"] == len(sets["sets"]) == 16
    assert sets["synset_names"] == SYNSETS and sets["headline"]["rows"] == ROWS


def test_legacy_iou_matches_both_references_on_every_pair(pairs):
    worst = 0.0
    for p in pairs:
        got = iou_3d_legacy_nocs(pred_box(p["class_id"], p["pred_RT"], p["pred_scales"]),
                                 gt_box(p["class_id"], p["gt_RT"], p["gt_scales"], p["handle_visibility"]),
                                 p["symmetric"])
        assert p["symmetric"] == symmetric(p["class_id"], p["handle_visibility"])
        for key in ("spd_iou", "nocs_iou"):
            assert abs(got - p[key]) <= IOU_TOL, (p["id"], p["kind"], key, got, p[key])
        # stored in float32 as the mAP functions do, the value is the references' exactly
        assert np.float32(got) == np.float32(p["spd_iou"]), (p["id"], p["kind"])
        worst = max(worst, abs(got - p["spd_iou"]))
    assert worst <= IOU_TOL


def test_rotation_and_translation_errors_match_the_references_on_every_pair(pairs):
    for p in pairs:
        Rp, tp, _ = _pose(p["pred_RT"])
        Rg, tg, _ = _pose(p["gt_RT"])
        sym = symmetric(p["class_id"], p["handle_visibility"])
        deg = rotation_errors_deg_reference(Rp[None], Rg[None], sym)[0, 0]
        cm = translation_errors_cm_reference(tp[None], tg[None])[0, 0]
        spd_deg, spd_cm = p["spd_rt_errors"]
        assert abs(deg - spd_deg) <= DEG_TOL, (p["id"], p["kind"], deg, spd_deg)
        assert abs(cm - spd_cm) <= CM_TOL, (p["id"], p["kind"], cm, spd_cm)
        nocs_deg, nocs_cm = p["nocs_rt_errors"]
        assert abs(cm - nocs_cm) <= CM_TOL
        if nocs_deg is not None:  # null: NOCS's unclipped arccos gave NaN; SPD (and we) clip
            assert abs(deg - nocs_deg) <= DEG_TOL, (p["id"], p["kind"], deg, nocs_deg)
        if p["kind"] == "shift_exact":  # exactly 2, 5 or 10 cm, as in both references
            assert cm == spd_cm == float(p["kind_param"])


# ---------------------------------------------------------------------------------------------
# sets.json
# ---------------------------------------------------------------------------------------------

SET_NAMES = [
    "D01_distinct_baseline", "D02_distinct_accurate", "D03_distinct_cluttered", "D04_distinct_noisy",
    "D05_distinct_symmetry", "D06_distinct_boundary", "D07_distinct_crowded", "D08_distinct_nocs_nan_flips",
    "D09_distinct_prematch_iou_0p1", "T01_ones_baseline", "T02_ones_cluttered", "T03_round1_baseline",
    "T04_round1_noisy", "T05_round1_cluttered", "T06_ones_small", "T07_tied_good_poor",
]


@pytest.fixture(scope="module")
def results(sets) -> dict[str, ap.AveragePrecisionResult]:
    return {entry["name"]: nocs_evaluate(entry, sets["grid"]) for entry in sets["sets"]}


@pytest.mark.parametrize("name", SET_NAMES)
def test_nocs_protocol_reproduces_the_reference_aps(name, sets, results):
    entry = next(e for e in sets["sets"] if e["name"] == name)
    got = headline_values(results[name], sets["headline"])
    checked = 0
    for reference in targets(entry):
        want = entry["outputs"][reference]
        for kind in ("iou_ap", "pose_ap"):
            for row in ROWS:
                mask = stable_mask(entry, reference, kind, row)
                g, w = np.asarray(got[kind][row]), np.asarray(want[kind][row], float)
                bad = mask & ~(np.abs(g - w) <= AP_TOL)
                assert not bad.any(), (name, reference, kind, row, g.tolist(), w.tolist())
                checked += int(mask.sum())
    assert checked > 0


@pytest.mark.parametrize("name", ["D01_distinct_baseline", "D06_distinct_boundary"])
def test_nocs_protocol_reproduces_the_full_reference_grids(name, sets, results):
    """Every IoU and (degree, cm) grid point; D06 degree index 0 (threshold 0°) is platform-dependent."""
    entry = next(e for e in sets["sets"] if e["name"] == name)
    r = results[name]
    iou = np.array([np.zeros(101)] + [r.iou_aps[c] for c in ap.NOCS_CATEGORIES] + [r.mean_iou_ap])
    pose = np.array([np.zeros((62, 22))] + [r.pose_aps[c] for c in ap.NOCS_CATEGORIES] + [r.mean_pose_ap])
    for reference in targets(entry):
        full = entry["full_grid"][reference]
        np.testing.assert_allclose(iou, np.asarray(full["iou_aps"], float), rtol=0, atol=AP_TOL)
        want = np.asarray(full["pose_aps"], float)
        first = 1 if name.startswith("D06") else 0
        np.testing.assert_allclose(pose[:, first:], want[:, first:], rtol=0, atol=AP_TOL)


def test_platform_dependent_entries_equal_one_of_the_references_configurations(sets, results):
    """Tie order (T02-T05, T07) and D09's threshold comparison vary between NumPy builds: each such
    value must equal the value of at least one configuration the references were run under."""
    unstable = 0
    for entry in sets["sets"]:
        got = headline_values(results[entry["name"]], sets["headline"])
        for reference in targets(entry):
            for kind in ("iou_ap", "pose_ap"):
                for row in ROWS:
                    mask = stable_mask(entry, reference, kind, row)
                    options = [np.asarray(entry["outputs"][reference][kind][row], float)]
                    options += [np.asarray(v[reference][kind][row], float) for v in entry["variants"].values()
                                if v != "same" and reference in v]
                    for k in np.flatnonzero(~mask):
                        unstable += 1
                        assert any(abs(got[kind][row][k] - o[k]) <= AP_TOL for o in options), \
                            (entry["name"], reference, kind, row, k)
    assert unstable > 0


def test_the_corrected_protocol_differs_from_the_references_on_ties(sets):
    """The corrected protocol is a different protocol (stable ties, exact IoU): not a reference target."""
    entry = next(e for e in sets["sets"] if e["name"] == "T01_ones_baseline")
    truth, preds = set_inputs(entry)
    grid = sets["grid"]
    r = evaluate(truth, preds, protocol="corrected", degree_thresholds=np.asarray(grid["degree_thresholds"], float),
                 shift_thresholds_cm=np.asarray(grid["shift_thresholds_cm"], float))
    got = headline_values(r, sets["headline"])
    want = entry["outputs"]["spd_compute_mAP"]
    assert any(abs(g - w) > AP_TOL for row in ROWS for g, w in zip(got["pose_ap"][row], want["pose_ap"][row]))
