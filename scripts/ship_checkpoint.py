"""Copy a finished run's model into checkpoints/ with its inference settings, config, log and curves.

    python scripts/ship_checkpoint.py --run out/ref1 --name selfsrpe_tabletop [--refinement-steps 30] [--pose-shape prior]
        [--refinement-learning-rate 0.05] [--shape-weight 0.25] [--polish-iterations 20]
        [--distinct-poses | --no-distinct-poses] [--yaw-candidates 6] [--ray-alignment | --no-ray-alignment]
        [--table-contact | --no-table-contact] [--silhouette-width bottle can] [--fast-steps 3]

Writes checkpoints/NAME.pt (the run's model.pt with ModelConfig.refinement steps and learning rate,
score.shape_weight, pose_shape, polish_iterations, ray_alignment, table_contact, silhouette_width and fast_steps set as given: the
inference settings the results table used) and checkpoints/NAME/ (config.yaml, log.jsonl, loss_curves.png of the run, and settings.json saying what
was changed). ``--run`` may also name a shipped ``.pt`` to change its inference settings only: the
folder's training files are kept and settings.json records the new overrides over the old ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from selfsrpe.model.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", required=True)
    parser.add_argument("--name", required=True)
    parser.add_argument("--refinement-steps", type=int)
    parser.add_argument("--pose-shape", choices=("reconstruction", "prior"))
    parser.add_argument("--refinement-learning-rate", type=float)
    parser.add_argument("--shape-weight", type=float, help="score.shape_weight (selfsrpe/model/pose_score.py)")
    parser.add_argument("--polish-iterations", type=int, help="ModelConfig.polish_iterations (0 = off)")
    parser.add_argument("--fast-steps", type=int, help="ModelConfig.fast_steps (the DDIM sampler's steps)")
    parser.add_argument("--distinct-poses", action=argparse.BooleanOptionalAction, default=None,
                        help="refinement.distinct_poses (selfsrpe/model/pose_refinement.py)")
    parser.add_argument("--yaw-candidates", type=int, help="refinement.yaw_candidates (0 = off)")
    parser.add_argument("--ray-alignment", action=argparse.BooleanOptionalAction, default=None,
                        help="ModelConfig.ray_alignment (selfsrpe/registration/ray_alignment.py)")
    parser.add_argument("--table-contact", action=argparse.BooleanOptionalAction, default=None,
                        help="ModelConfig.table_contact (selfsrpe/registration/table_contact.py)")
    parser.add_argument("--silhouette-width", nargs="*", metavar="CATEGORY",
                        help="ModelConfig.silhouette_width (selfsrpe/registration/silhouette_width.py); none = off")
    args = parser.parse_args(argv)
    run = Path(args.run)
    retune = run.suffix == ".pt"
    model, extra = load_checkpoint(run if retune else run / "model.pt")
    cfg = model.config
    refinement = cfg.refinement
    if args.refinement_steps is not None:
        refinement = dataclasses.replace(refinement, steps=args.refinement_steps)
    if args.refinement_learning_rate is not None:
        refinement = dataclasses.replace(refinement, learning_rate=args.refinement_learning_rate)
    if args.distinct_poses is not None:
        refinement = dataclasses.replace(refinement, distinct_poses=args.distinct_poses)
    if args.yaw_candidates is not None:
        refinement = dataclasses.replace(refinement, yaw_candidates=args.yaw_candidates)
    cfg = dataclasses.replace(cfg, refinement=refinement)  # validated by RefinementConfig
    if args.shape_weight is not None:
        cfg = dataclasses.replace(cfg, score=dataclasses.replace(cfg.score, shape_weight=args.shape_weight))
    if args.pose_shape is not None:
        cfg = dataclasses.replace(cfg, pose_shape=args.pose_shape)
    if args.polish_iterations is not None:
        cfg = dataclasses.replace(cfg, polish_iterations=args.polish_iterations)  # validated by ModelConfig
    if args.ray_alignment is not None:
        cfg = dataclasses.replace(cfg, ray_alignment=args.ray_alignment)
    if args.table_contact is not None:
        cfg = dataclasses.replace(cfg, table_contact=args.table_contact)
    if args.silhouette_width is not None:
        cfg = dataclasses.replace(cfg, silhouette_width=tuple(args.silhouette_width))  # validated by ModelConfig
    if args.fast_steps is not None:
        cfg = dataclasses.replace(cfg, fast_steps=args.fast_steps)  # validated by ModelConfig
    model.config = cfg
    out = REPO / "checkpoints"
    folder = out / args.name
    folder.mkdir(parents=True, exist_ok=True)
    overrides = {"refinement.steps": args.refinement_steps, "refinement.learning_rate": args.refinement_learning_rate,
                 "score.shape_weight": args.shape_weight, "pose_shape": args.pose_shape,
                 "polish_iterations": args.polish_iterations, "refinement.distinct_poses": args.distinct_poses,
                 "refinement.yaw_candidates": args.yaw_candidates, "ray_alignment": args.ray_alignment,
                 "table_contact": args.table_contact,
                 "silhouette_width": args.silhouette_width, "fast_steps": args.fast_steps}
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if retune:  # keep the training files and the run's name; later overrides win
        settings = json.loads((folder / "settings.json").read_text())
        settings["inference_overrides"] = {**settings.get("inference_overrides", {}), **overrides}
        source = extra.get("shipped_from", str(run))
    else:
        for name in ("config.yaml", "log.jsonl", "loss_curves.png"):
            shutil.copy2(run / name, folder / name)
        settings = {"run": str(run), "inference_overrides": overrides}
        source = str(run)
    path = save_checkpoint(model, out / f"{args.name}.pt", {**extra, "shipped_from": source})
    (folder / "settings.json").write_text(json.dumps(settings, indent=1))
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB) and {folder}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
