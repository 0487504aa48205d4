"""scripts/pose_ambiguity.py's counts: which wrong estimates are search failures and what the flips change."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _script():
    spec = importlib.util.spec_from_file_location("pose_ambiguity_script", REPO / "scripts" / "pose_ambiguity.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _row(category, error, truth_score, flip_error, score=1.0):
    return {"category": category, "error_deg": error, "refined_truth_score": truth_score,
            "best_flip_error_deg": flip_error, "score": score}


def test_summary_counts_search_failures_ties_and_what_the_best_flip_does():
    rows = [
        _row("bowl", 170.0, 0.8, 10.0),   # wrong, the truth scores better, the flip puts it right
        _row("bowl", 160.0, 1.1, 165.0),  # wrong, the truth scores worse (a preference of the score)
        _row("bowl", 10.0, 1.0, 175.0),   # right, and the flip makes it wrong
        _row("mug", 50.0, 1.0, 50.0),     # wrong, a tie: not a search failure
    ]
    out = _script().summary(rows, wrong_deg=45.0)
    bowl, mug, everything = out["bowl"], out["mug"], out["all"]
    assert (bowl["instances"], bowl["wrong"], bowl["wrong_beyond_135_deg"]) == (3, 2, 2)
    assert bowl["wrong_where_refined_truth_scores_better"] == 1
    assert (bowl["wrong_put_right_by_best_flip"], bowl["right_made_wrong_by_best_flip"]) == (1, 1)
    assert bowl["wrong_median_relative_score_gap"] == pytest.approx(-0.05)  # median of -0.2 and +0.1
    assert (mug["wrong"], mug["wrong_where_refined_truth_scores_better"], mug["wrong_beyond_135_deg"]) == (1, 0, 0)
    assert (everything["instances"], everything["wrong"]) == (4, 3)


def test_the_seed_range_must_not_be_empty():
    with pytest.raises(SystemExit):
        _script().main(["--seeds", "5", "5"])
