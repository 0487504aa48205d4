"""The small-scale ablation table of issue 10 (deliverable 8): one base configuration, one seed, one
term or component off per row; each row trained and evaluated the same way.

    python scripts/ablate.py --out out/ablation [--config configs/train_reference.yaml] \
        [--pretrain-steps 120] [--refine-steps 60] [--data-train data/train_tabletop] \
        [--data-eval data/heldout_tabletop] [--max-scenes 12] [--rows full,no_upright] [--seed N]

Rows (``ROWS``; ``--rows`` takes their names or labels, comma-separated):
- full: the base configuration (``--config`` with the two phases' step counts replaced);
- the paper's training-scheme rows: no_zero_conv (``model.ablation.zero_convolution`` false),
  no_trainable_copy (``model.ablation.trainable_copy`` false), base_only (the full run's
  ``pretrained.pt``: the same run as "full", no extra training), no_latent
  (``model.ablation.latent_condition`` false);
- each pose-objective term off: no_render_pose (``losses.render_pose`` 0 in both phases),
  no_observed_score (``losses.observed_score`` 0 in both phases), no_upright
  (``model.score.upright_weight`` 0, in training and at evaluation).
Diffusion off is no row: the shape decoder would be untrained.

Each row trains into OUT/<row>/run (a finished run, one with ``model.pt``, is reused after checking
that it was trained with this row's configuration; an unfinished one, with ``config.yaml``, is
resumed), then is evaluated with the fast sampler on ``--data-eval`` into OUT/<row>/report. A row
that fails is recorded with its error (traceback in OUT/<row>/error.txt) and the others go on.
OUT/ablation.md holds the Markdown table, OUT/ablation.json the numbers; a later call with
``--rows`` updates those rows and keeps the others. Training minutes are the run's wall time from
its log.jsonl ('seconds', summed over resumed segments; the time lost to a kill after the last
checkpoint is not counted); for base_only, the pretrain phase's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import traceback
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import yaml  # noqa: E402

from simgen.config import as_plain_dict, load_dataclass  # noqa: E402
from selfsrpe.training.config import TrainingConfig, load_training_config  # noqa: E402

METRICS = ("iou50", "iou75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm", "chamfer")
HEAD = ("IoU50", "IoU75", "5°2cm", "5°5cm", "10°2cm", "10°5cm", "CD ×10⁻³")


@dataclasses.dataclass(frozen=True)
class Row:
    """One row: its name (folder), label (table), the row whose run it evaluates (itself unless it
    shares another's run), which checkpoint of that run, and whether evaluation drops the upright term."""

    name: str
    label: str
    run_of: str | None = None
    checkpoint: str = "model.pt"
    upright_at_eval: bool = True

    @property
    def run_row(self) -> str:
        return self.run_of or self.name


ROWS = (
    Row("full", "full method"),
    Row("no_zero_conv", "w/o zero-convolution"),
    Row("no_trainable_copy", "w/o trainable copy"),
    Row("base_only", "base model only", run_of="full", checkpoint="pretrained.pt"),
    Row("no_latent", "no latent condition"),
    Row("no_render_pose", "no render_pose term"),
    Row("no_observed_score", "no observed_score term"),
    Row("no_upright", "no upright term", upright_at_eval=False),
)
ROW_BY_NAME = {r.name: r for r in ROWS}


def base_config(path: str | Path | None, pretrain_steps: int, refine_steps: int, seed: int | None = None) -> TrainingConfig:
    """The configuration every row starts from: ``path``'s, with the two phases' step counts (and the seed) replaced."""
    base = load_training_config(path)
    base = dataclasses.replace(base, pretrain=dataclasses.replace(base.pretrain, steps=pretrain_steps),
                               refine=dataclasses.replace(base.refine, steps=refine_steps))
    return base if seed is None else dataclasses.replace(base, seed=seed)


def _ablation(config: TrainingConfig, **switches) -> TrainingConfig:
    model = dataclasses.replace(config.model, ablation=dataclasses.replace(config.model.ablation, **switches))
    return dataclasses.replace(config, model=model)


def _losses(config: TrainingConfig, **weights) -> TrainingConfig:
    phases = {name: dataclasses.replace(getattr(config, name),
                                        losses=dataclasses.replace(getattr(config, name).losses, **weights))
              for name in ("pretrain", "refine")}
    return dataclasses.replace(config, **phases)


def variant(base: TrainingConfig, row: str) -> TrainingConfig:
    """The training configuration of row ``row`` (rows sharing another's run get that run's)."""
    row = ROW_BY_NAME[row].run_row
    if row == "full":
        return base
    if row == "no_zero_conv":
        return _ablation(base, zero_convolution=False)
    if row == "no_trainable_copy":
        return _ablation(base, trainable_copy=False)
    if row == "no_latent":
        return _ablation(base, latent_condition=False)
    if row == "no_render_pose":
        return _losses(base, render_pose=0.0)
    if row == "no_observed_score":
        return _losses(base, observed_score=0.0)
    if row == "no_upright":
        model = dataclasses.replace(base.model, score=dataclasses.replace(base.model.score, upright_weight=0.0))
        return dataclasses.replace(base, model=model)
    raise KeyError(row)


def variants(base: TrainingConfig) -> dict[str, TrainingConfig]:
    """Every row's training configuration, by row name."""
    return {r.name: variant(base, r.name) for r in ROWS}


#: The shipped model's inference settings (README, docs/training.md): pose the prior, refine 30 steps.
SHIPPED_INFERENCE = {"refinement_steps": 30, "pose_shape": "prior"}


def estimator_settings(row: str) -> dict:
    """The NetworkEstimatorConfig of row ``row``: the fast sampler with the shipped model's inference
    settings; the trained upright weight or 0."""
    settings = {"sampler": "fast", **SHIPPED_INFERENCE}
    if not ROW_BY_NAME[row].upright_at_eval:
        settings["upright_weight"] = 0.0
    return settings


def pick_rows(spec: str | None) -> list[Row]:
    """``--rows``: names or labels, comma-separated; None = every row."""
    if not spec:
        return list(ROWS)
    by_key = {**ROW_BY_NAME, **{r.label: r for r in ROWS}}
    picked = []
    for key in (k.strip() for k in spec.split(",") if k.strip()):
        if key not in by_key:
            raise SystemExit(f"--rows: unknown row {key!r}; rows: {', '.join(r.name for r in ROWS)}")
        if by_key[key] not in picked:
            picked.append(by_key[key])
    return picked


def training_minutes(log: Path, phase: str | None = None) -> float | None:
    """Wall minutes from log.jsonl's 'seconds' (restarting at 0 on resume: the segments are summed),
    over the records of ``phase`` only when given."""
    if not log.exists():
        return None
    total, last = 0.0, None
    for line in log.read_text().splitlines():
        if not line.strip():
            continue
        record = json.loads(line)
        if phase is not None and record.get("phase") != phase:
            continue
        seconds = float(record["seconds"])
        if last is not None and seconds < last:
            total += last
        last = seconds
    return None if last is None else (total + last) / 60.0


def ensure_run(run: Path, config: TrainingConfig, data_train: str | Path, progress: bool) -> Path:
    """Train ``run`` under ``config``, reusing it when finished and resuming it when started."""
    from selfsrpe.training.trainer import train

    saved = run / "config.yaml"
    if (run / "model.pt").exists():
        stored = load_dataclass(TrainingConfig, yaml.safe_load(saved.read_text()), str(saved))
        if stored != config:
            raise RuntimeError(f"{run}: finished with another configuration than this row's; use another --out")
        return run
    return train([data_train], run, config, resume=saved.exists(), progress=progress)


def evaluate_row(row: Row, out: Path, base: TrainingConfig, args, trained: dict) -> dict:
    from selfsrpe.estimators.registry import make_estimator
    from selfsrpe.evaluation.runner import evaluate_estimator

    config = variant(base, row.name)
    run = out / row.run_row / "run"
    if row.run_row not in trained:  # one attempt per run, even when two rows share it
        try:
            ensure_run(run, config, args.data_train, not args.quiet)
            trained[row.run_row] = None
        except Exception as error:  # noqa: BLE001
            trained[row.run_row] = error
            raise
    if trained[row.run_row] is not None:
        raise RuntimeError(f"training of {run} failed: {trained[row.run_row]!r}")
    folder = out / row.name
    settings_path = folder / "estimator.yaml"
    folder.mkdir(parents=True, exist_ok=True)
    settings_path.write_text(yaml.safe_dump(estimator_settings(row.name), sort_keys=False))
    checkpoint = run / row.checkpoint
    estimator = make_estimator(str(checkpoint), data_dir=args.data_eval, config=settings_path)
    evaluate_estimator(estimator, args.data_eval, folder / "report", max_scenes=args.max_scenes, overlay_scenes=1,
                       progress=not args.quiet)
    metrics = json.loads((folder / "report" / "metrics.json").read_text())
    differs = {k: v for k, v in _flat(as_plain_dict(config)).items() if _flat(as_plain_dict(base)).get(k) != v}
    return {"label": row.label, "run": str(run), "checkpoint": str(checkpoint), "config_changes": differs,
            "estimator": estimator_settings(row.name), "mean": metrics["mean"],
            "nocs_mean": metrics["protocols"]["nocs"]["mean"], "scenes": metrics["scenes"],
            "objects": metrics["objects"], "seconds_per_object": metrics["seconds_per_object"],
            "training_minutes": training_minutes(run / "log.jsonl", "pretrain" if row.checkpoint == "pretrained.pt" else None),
            "report": str(folder / "report"), "error": None}


def _flat(tree, prefix: str = "") -> dict:
    if isinstance(tree, dict):
        flat = {}
        for key, value in tree.items():
            flat.update(_flat(value, f"{prefix}{key}."))
        return flat
    return {prefix[:-1]: tree}


def table(results: dict, header: str) -> str:
    lines = [header, "", "| row | " + " | ".join(HEAD) + " | training min |", "|---|" + "---:|" * (len(HEAD) + 1)]
    for row in ROWS:
        r = results.get(row.name)
        if r is None:
            continue
        if r.get("error"):
            lines.append(f"| {row.label} | " + " | ".join("–" for _ in HEAD) + f" | error: {_cell(r['error'])} |")
            continue
        cells = []
        for m in METRICS:
            v = r["mean"].get(m)
            cells.append("–" if v is None or v != v else f"{v:.2f}" if m == "chamfer" else f"{v:.1f}")
        minutes = r.get("training_minutes")
        lines.append(f"| {row.label} | " + " | ".join(cells) + f" | {'–' if minutes is None else f'{minutes:.1f}'} |")
    return "\n".join(lines) + "\n"


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")[:200]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--config", default=str(REPO / "configs" / "train_reference.yaml"), help="base TrainingConfig")
    parser.add_argument("--pretrain-steps", type=int, default=120)
    parser.add_argument("--refine-steps", type=int, default=60)
    parser.add_argument("--seed", type=int, help="override the base configuration's seed (one seed for every row)")
    parser.add_argument("--data-train", default="data/train_tabletop")
    parser.add_argument("--data-eval", default="data/heldout_tabletop")
    parser.add_argument("--max-scenes", type=int, default=12)
    parser.add_argument("--rows", help="comma-separated row names or labels: " + ", ".join(r.name for r in ROWS))
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = base_config(args.config, args.pretrain_steps, args.refine_steps, args.seed)
    rows = pick_rows(args.rows)
    results_path = out / "ablation.json"
    stored = json.loads(results_path.read_text()) if results_path.exists() else {}
    settings = {"base_config": args.config, "pretrain_steps": args.pretrain_steps, "refine_steps": args.refine_steps,
                "seed": base.seed, "data_train": args.data_train, "data_eval": args.data_eval,
                "max_scenes": args.max_scenes}
    if stored and any(stored.get(k) != v for k, v in settings.items()):
        print(f"{results_path}: earlier rows used other settings; they are dropped from the table", file=sys.stderr)
        stored = {}
    results = stored.get("rows", {})
    trained: dict = {}
    for row in rows:
        print(f"== {row.name} ({row.label})", flush=True)
        try:
            results[row.name] = evaluate_row(row, out, base, args, trained)
            (out / row.name / "error.txt").unlink(missing_ok=True)
        except Exception as error:  # noqa: BLE001 - a failing row must not lose the others
            (out / row.name).mkdir(parents=True, exist_ok=True)
            (out / row.name / "error.txt").write_text(traceback.format_exc())
            results[row.name] = {"label": row.label, "error": f"{type(error).__name__}: {error}",
                                 "run": str(out / row.run_row / "run")}
            print(f"{row.name}: FAILED {type(error).__name__}: {error}", file=sys.stderr, flush=True)
        results_path.write_text(json.dumps({**settings, "rows": results}, indent=1))
    header = (f"Ablations (issue 10): base `{args.config}` with {args.pretrain_steps} pretrain + {args.refine_steps} "
              f"refine steps, seed {base.seed}, trained on `{args.data_train}`; fast sampler on `{args.data_eval}` "
              f"({args.max_scenes} scenes). AP in %, corrected protocol; CD: shape Chamfer ×10⁻³ (NOCS units).")
    text = table(results, header)
    (out / "ablation.md").write_text(text)
    print(text)
    return 1 if any(results[r.name].get("error") for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
