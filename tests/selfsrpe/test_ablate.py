"""scripts/ablate.py: each row's training configuration differs from the full one in exactly its
intended fields (no training here)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from simgen.config import as_plain_dict

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def ablate():
    spec = importlib.util.spec_from_file_location("ablate_script", REPO / "scripts" / "ablate.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the class is made
    spec.loader.exec_module(module)
    return module


def _flat(tree, prefix=""):
    if isinstance(tree, dict):
        out = {}
        for key, value in tree.items():
            out.update(_flat(value, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: tree}


EXPECTED = {
    "full": {},
    "no_zero_conv": {"model.ablation.zero_convolution": False},
    "no_trainable_copy": {"model.ablation.trainable_copy": False},
    "base_only": {},
    "no_latent": {"model.ablation.latent_condition": False},
    "no_render_pose": {"pretrain.losses.render_pose": 0.0, "refine.losses.render_pose": 0.0},
    "no_observed_score": {"pretrain.losses.observed_score": 0.0, "refine.losses.observed_score": 0.0},
    "no_upright": {"model.score.upright_weight": 0.0},
}


def test_base_replaces_only_the_step_counts(ablate):
    from selfsrpe.training.config import load_training_config

    path = REPO / "configs" / "train_reference.yaml"
    reference = _flat(as_plain_dict(load_training_config(path)))
    base = _flat(as_plain_dict(ablate.base_config(path, 7, 3)))
    assert {k for k in base if base[k] != reference[k]} == {"pretrain.steps", "refine.steps"}
    assert (base["pretrain.steps"], base["refine.steps"]) == (7, 3)
    assert ablate.base_config(path, 7, 3, seed=5).seed == 5


def test_each_row_changes_exactly_its_fields(ablate):
    base = ablate.base_config(REPO / "configs" / "train_reference.yaml", 7, 3)
    variants = ablate.variants(base)
    assert set(variants) == set(EXPECTED) == {r.name for r in ablate.ROWS}
    full = _flat(as_plain_dict(variants["full"]))
    assert variants["full"] == base
    for name, config in variants.items():
        flat = _flat(as_plain_dict(config))
        assert flat.keys() == full.keys()
        changed = {k: flat[k] for k in flat if flat[k] != full[k]}
        assert changed == EXPECTED[name], name
    # the switched-off terms are on in the base, so every row really changes something
    assert base.model.score.upright_weight > 0
    assert base.pretrain.losses.render_pose > 0 and base.refine.losses.observed_score > 0


def test_shared_run_and_evaluation_settings(ablate):
    rows = ablate.ROW_BY_NAME
    assert rows["base_only"].run_row == "full" and rows["base_only"].checkpoint == "pretrained.pt"
    assert all(r.run_row == r.name and r.checkpoint == "model.pt" for r in ablate.ROWS if r.name != "base_only")
    assert ablate.estimator_settings("no_upright") == {"sampler": "fast", **ablate.SHIPPED_INFERENCE, "upright_weight": 0.0}
    for r in ablate.ROWS:
        if r.name != "no_upright":
            assert ablate.estimator_settings(r.name) == {"sampler": "fast", **ablate.SHIPPED_INFERENCE}
    assert [r.name for r in ablate.pick_rows("full, no upright term,full")] == ["full", "no_upright"]
    with pytest.raises(SystemExit):
        ablate.pick_rows("no such row")


def test_training_minutes_sums_resumed_segments(ablate, tmp_path):
    log = tmp_path / "log.jsonl"
    records = [("pretrain", 30), ("pretrain", 60), ("pretrain", 12), ("refine", 42), ("refine", 6)]
    log.write_text("".join(json.dumps({"step": i, "phase": p, "seconds": s}) + "\n" for i, (p, s) in enumerate(records)))
    assert ablate.training_minutes(log) == pytest.approx((60 + 42 + 6) / 60)
    assert ablate.training_minutes(log, "pretrain") == pytest.approx((60 + 12) / 60)
    assert ablate.training_minutes(tmp_path / "missing.jsonl") is None
