"""Command line: ``selfsrpe evaluate``, ``selfsrpe train`` and ``selfsrpe model``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from simgen.dataset.formats import FORMATS


def _evaluate(args) -> int:
    from selfsrpe.estimators.registry import make_estimator
    from selfsrpe.evaluation.runner import evaluate_estimator

    estimator = make_estimator(args.estimator, data_dir=args.data, seed=args.seed, config=args.estimator_config,
                               data_format=args.format)
    result = evaluate_estimator(estimator, args.data, args.out, max_scenes=args.max_scenes,
                                overlay_scenes=args.overlays, protocol=args.protocol, data_format=args.format,
                                import_seed=args.seed)
    print((result.report_dir / "metrics.md").read_text())
    print(f"report: {result.report_dir}/ (metrics.json, metrics.md, map_curves.png, scene overlays)")
    return 0


def _model(args) -> int:
    import torch
    import yaml

    from simgen.config import as_plain_dict
    from selfsrpe.model.config import ModelConfig, load_model_config
    from selfsrpe.model.figures import draw_pyramid, parameter_table
    from selfsrpe.model.network import SelfSRPE

    if args.checkpoint and args.config:
        raise ValueError("give --config or --checkpoint, not both (a checkpoint holds its config)")
    if args.checkpoint:
        from selfsrpe.estimators.network import resolve_checkpoint
        from selfsrpe.model.checkpoint import load_checkpoint

        model, _ = load_checkpoint(resolve_checkpoint(args.checkpoint))
    else:
        model = SelfSRPE.initialised(load_model_config(args.config) if args.config else ModelConfig(), args.seed)
        if args.refine:
            model.start_refinement()
    model.eval()
    print(yaml.safe_dump(as_plain_dict(model.config), sort_keys=False).rstrip())
    print(f"\nphase: {model.phase}\n\n| module | parameters | trainable |\n|---|---:|---:|")
    rows = parameter_table(model)
    for name, total, trainable in rows:
        print(f"| {name} | {total:,} | {trainable:,} |")
    print(f"| **total** | {sum(r[1] for r in rows):,} | {sum(r[2] for r in rows):,} |")
    if args.data:
        from simgen.dataset.formats import open_observations
        from selfsrpe.data.batching import view_batch
        from selfsrpe.randomness import item_generators

        reader = open_observations(args.data)
        index = reader.indices[0] if args.scene is None else args.scene
        view = reader.scene(index).views[0]
        cfg = model.config
        rng, generator = item_generators(args.seed, index, 0)
        batch, categories = view_batch(view, reader.priors(), cfg.observed_points, cfg.prior_points, rng,
                                       f"scene {index}", colour_channels=cfg.encoder.colour_channels)
        with torch.no_grad():
            encoded, centroid, extent = model.encode(batch, generator)
            hyp = model.hypotheses(encoded, centroid, extent)
        for i, category in enumerate(categories):
            path = draw_pyramid(batch, encoded, i, Path(args.out) / f"pyramid_scene_{index:06d}_instance_{i}.png", hyp,
                                shape_guided=cfg.ablation.sampling == "shape_guided",
                                title=f"scene {index}, instance {int(view.instance_ids[i])} ({category}), "
                                      f"{model.phase} model")
            print(f"wrote {path}")
    return 0


def _train(args) -> int:
    from selfsrpe.training.config import load_training_config
    from selfsrpe.training.trainer import CONFIG_NAME, train

    config_path = args.config
    if args.resume and config_path is None:
        config_path = Path(args.out) / CONFIG_NAME
    config = load_training_config(config_path)
    labels = None
    if args.supervised:
        # The one training module that reads ground truth: the supervised reference (named as such).
        from selfsrpe.training.supervised import GroundTruthLabels

        labels = GroundTruthLabels(args.data, data_format=args.format, import_seed=args.seed)
    run = train(args.data, args.out, config, resume=args.resume, seed=args.seed, labels=labels,
                stop_after=args.stop_after, data_format=args.format, import_seed=args.seed)
    print(f"run: {run}/ (model.pt, checkpoint.pt, log.jsonl, loss_curves.png, config.yaml)")
    return 0


FORMAT_HELP = ("layout of --data: native (manifest.json + observations/), nocs (scene_*/NNNN_depth.png + _meta.txt; "
               "gts/ pickles for evaluation) or bop (NNNNNN/scene_camera.json; scene_gt.json + models/ for "
               "evaluation); detected from the folder when omitted. An import without simgen_export.json draws "
               "its points with --seed (default 0); see docs/formats.md")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="selfsrpe", description="Self-SRPE: estimators and NOCS-protocol evaluation.")
    sub = parser.add_subparsers(dest="command", required=True)
    e = sub.add_parser("evaluate", help="score an estimator on a simgen dataset")
    e.add_argument("--data", required=True, help="dataset folder: simgen's own, or NOCS (REAL275/CAMERA25) or BOP layout")
    e.add_argument("--format", choices=FORMATS, help=FORMAT_HELP)
    e.add_argument("--estimator", required=True, help="oracle | centroid | icp | a Self-SRPE checkpoint (.pt) or run folder holding model.pt")
    e.add_argument("--out", required=True, help="report folder")
    e.add_argument("--max-scenes", type=int, help="only the first N scenes")
    e.add_argument("--overlays", type=int, default=3, help="scenes to draw boxes and shapes for")
    e.add_argument("--estimator-config", metavar="FILE.yaml",
                   help="settings of the estimator (icp: any IcpConfig fields, see selfsrpe/estimators/icp.py; a checkpoint: sampler fast|full, upright_weight, seed, see configs/network_*.yaml)")
    e.add_argument("--seed", type=int, help="seed of randomised estimators (default: the configuration's, 0)")
    e.add_argument("--protocol", choices=("corrected", "nocs"), default="corrected",
                   help="protocol of the per-category table, metrics.json 'mean' and the curves: corrected (exact "
                        "IoU, stable ties; default) or nocs (the NOCS/SPD reference code number for number, for "
                        "published tables); the report shows both protocols' mean rows, labelled")
    e.set_defaults(func=_evaluate)
    t = sub.add_parser("train", help="train Self-SRPE on unlabeled simgen datasets (pretrain, then refine)")
    t.add_argument("--data", required=True, nargs="+",
                   help="dataset folder(s), simgen's own, NOCS or BOP layout; only observations and priors are read")
    t.add_argument("--format", choices=FORMATS, help=FORMAT_HELP)
    t.add_argument("--out", required=True, help="run folder (new, or an interrupted run with --resume)")
    t.add_argument("--config", help="training configuration YAML (default: the built-in defaults; see configs/)")
    t.add_argument("--resume", action="store_true", help="continue the interrupted run in --out from its last checkpoint")
    t.add_argument("--seed", type=int, help="seed of the weights and of every batch (overrides the configuration)")
    t.add_argument("--supervised", action="store_true",
                   help="the supervised reference: also train on the datasets' ground-truth poses and shapes")
    t.add_argument("--stop-after", type=int, help=argparse.SUPPRESS)  # tests: stop early, as a crash would
    t.set_defaults(func=_train)
    m = sub.add_parser("model", help="describe a Self-SRPE network; draw its pyramid on a scene")
    m.add_argument("--config", help="model configuration YAML (default: the built-in defaults)")
    m.add_argument("--checkpoint", help="a checkpoint (.pt) or a run folder holding model.pt, instead of --config")
    m.add_argument("--refine", action="store_true", help="add the refinement phase's control branch (with --config)")
    m.add_argument("--data", help="simgen dataset folder: draw what each stage keeps for one scene's instances")
    m.add_argument("--scene", type=int, help="scene index (default: the first)")
    m.add_argument("--out", default="model_figures", help="folder for the pictures (default: model_figures)")
    m.add_argument("--seed", type=int, default=0, help="seed of the initial weights and of point subsampling")
    m.set_defaults(func=_model)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (FileNotFoundError, FileExistsError, ValueError, KeyError, NotImplementedError) as exc:
        print(f"selfsrpe {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
