"""The results table of issue 10: every estimator on one held-out set, same scenes, same run.

    python scripts/results_table.py --data data/heldout_tabletop --run out/ref1 --supervised-run out/sup1 \
        --out out/results_tabletop [--upright | --no-upright] [--max-scenes N] [--skip-full]

Rows: oracle, centroid, ICP, ICP with the upright signal (configs/icp_upright.yaml, when it
exists and --upright), ICP with the depth alignment along the rays as well (configs/
icp_upright_ray_alignment.yaml; icp_ray_alignment.yaml with --no-upright), ICP with every extra
signal of the shipped network (configs/icp_all_signals.yaml: also the table contact and the
silhouette width; icp_all_signals_pile.yaml with --no-upright), the pretrained base alone
(RUN/pretrained.pt, paper ablation V3), the
refined self-supervised model with the fast and the full sampler, and the supervised reference.
Each row's report (metrics.json, metrics.md, curves) lands in OUT/<row>/; OUT/results.md holds the
mean table (corrected protocol, with the nocs-protocol IoU50 beside it) and per-category tables;
OUT/results.json the numbers. ``--no-upright`` evaluates the networks without their upright term
(recipes whose objects do not stand: pile).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from selfsrpe.estimators.registry import make_estimator  # noqa: E402
from selfsrpe.evaluation.runner import evaluate_estimator  # noqa: E402

METRICS = ("iou25", "iou50", "iou75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm", "10deg10cm", "chamfer")
HEAD = ("IoU25", "IoU50", "IoU75", "5°2cm", "5°5cm", "10°2cm", "10°5cm", "10°10cm", "CD ×10⁻³")


NETWORK_SETTINGS = ""  # extra NetworkEstimatorConfig lines for every network row (--network-settings)


def _network_config(tmp: Path, sampler: str, upright: bool) -> Path:
    path = tmp / f"network_{sampler}_{'up' if upright else 'noup'}.yaml"
    path.write_text(f"sampler: {sampler}\n" + ("" if upright else "upright_weight: 0.0\n") + NETWORK_SETTINGS)
    return path


def _store_row(path: Path, label: str, entry: dict) -> dict:
    """Add one row to ``path`` (results.json) as it is on disk now, atomically, and return the rows.

    Re-read before every write, so that two runs filling different rows of one table (one per core)
    do not drop each other's rows."""
    results = json.loads(path.read_text()) if path.exists() else {}
    results[label] = entry
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(results, indent=1))
    os.replace(tmp, path)
    return results


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--run", required=True, help="self-supervised run folder (model.pt, pretrained.pt)")
    parser.add_argument("--supervised-run", help="run folder of selfsrpe train --supervised")
    parser.add_argument("--out", required=True)
    parser.add_argument("--max-scenes", type=int)
    parser.add_argument("--no-upright", action="store_true", help="networks and ICP without the upright term")
    parser.add_argument("--skip-full", action="store_true", help="leave out the full (T-step) sampler row")
    parser.add_argument("--rows", help="\";\"-separated subset of row labels to (re)compute")
    parser.add_argument("--network-settings", default="",
                        help='NetworkEstimatorConfig overrides for every network row, ";"-separated, '
                             'e.g. "refinement_steps: 30;pose_shape: prior"')
    parser.add_argument("--full-max-scenes", type=int, help="scenes for the full-sampler row (default: --max-scenes)")
    args = parser.parse_args(argv)
    global NETWORK_SETTINGS
    NETWORK_SETTINGS = "".join(part.strip() + "\n" for part in args.network_settings.split(";") if part.strip())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp())
    upright = not args.no_upright
    run = Path(args.run)
    rows = [("oracle", "oracle", None), ("centroid", "centroid", None), ("ICP", "icp", None)]
    if upright and (REPO / "configs" / "icp_upright.yaml").exists():
        rows.append(("ICP + upright", "icp", REPO / "configs" / "icp_upright.yaml"))
    # the depth alignment along the rays that the shipped network applies (IcpConfig.ray_alignment)
    aligned = REPO / "configs" / ("icp_upright_ray_alignment.yaml" if upright else "icp_ray_alignment.yaml")
    if aligned.exists():
        rows.append(("ICP + upright + ray alignment" if upright else "ICP + ray alignment", "icp", aligned))
    # ... and the table contact and silhouette width: every extra signal the shipped network uses
    every = REPO / "configs" / ("icp_all_signals.yaml" if upright else "icp_all_signals_pile.yaml")
    if every.exists():
        rows.append(("ICP + all signals of the network", "icp", every))
    if (run / "pretrained.pt").exists():
        rows.append(("base model only (V3), fast", str(run / "pretrained.pt"), _network_config(tmp, "fast", upright)))
    rows.append(("self-supervised, fast", str(run / "model.pt"), _network_config(tmp, "fast", upright)))
    if not args.skip_full:
        rows.append(("self-supervised, full", str(run / "model.pt"), _network_config(tmp, "full", upright)))
    if args.supervised_run:
        rows.append(("supervised reference, fast", str(Path(args.supervised_run) / "model.pt"),
                     _network_config(tmp, "fast", upright)))
    wanted = None if not args.rows else {r.strip() for r in args.rows.split(";")}
    results = json.loads((out / "results.json").read_text()) if (out / "results.json").exists() else {}
    for label, name, config in rows:
        if wanted is not None and label not in wanted:
            continue
        folder = out / label.replace(" ", "_").replace(",", "").replace("(", "").replace(")", "").replace("+", "plus")
        estimator = make_estimator(name, data_dir=args.data, config=config)
        scenes = args.full_max_scenes if label.endswith(", full") and args.full_max_scenes else args.max_scenes
        result = evaluate_estimator(estimator, args.data, folder, max_scenes=scenes, overlay_scenes=2)
        metrics = json.loads((folder / "metrics.json").read_text())
        entry = {"estimator": name, "config": None if config is None else Path(config).read_text(),
                 "mean": metrics["mean"], "nocs_mean": metrics["protocols"]["nocs"]["mean"],
                 "per_category": metrics["per_category"], "scenes": metrics["scenes"],
                 "objects": metrics["objects"], "seconds_per_object": metrics["seconds_per_object"],
                 "report": str(folder)}
        results = _store_row(out / "results.json", label, entry)
        print(f"{label}: " + ", ".join(f"{m} {metrics['mean'][m]:.1f}" for m in METRICS if m in metrics["mean"]),
              flush=True)
        del result
    results = json.loads((out / "results.json").read_text()) if (out / "results.json").exists() else {}
    lines = [f"Held-out set `{args.data}`; AP in %, corrected protocol; CD: shape Chamfer ×10⁻³ (NOCS units).", "",
             "| estimator | " + " | ".join(HEAD) + " | s/object |", "|---|" + "---:|" * (len(HEAD) + 1)]
    for label, r in results.items():
        cells = ["–" if r["mean"].get(m) is None else f"{r['mean'][m]:.2f}" if m == "chamfer" else f"{r['mean'][m]:.1f}"
                 for m in METRICS]
        lines.append(f"| {label} ({r['scenes']} scenes) | " + " | ".join(cells) + f" | {r['seconds_per_object']:.2f} |")
    for metric in ("iou50", "5deg5cm", "10deg5cm"):
        categories = sorted(next(iter(results.values()))["per_category"])
        lines += ["", f"**{metric} per category**", "", "| estimator | " + " | ".join(categories) + " |",
                  "|---|" + "---:|" * len(categories)]
        for label, r in results.items():
            lines.append(f"| {label} | " + " | ".join(f"{r['per_category'][c][metric]:.1f}" for c in categories) + " |")
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
