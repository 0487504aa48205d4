"""Copy a finished run's model into checkpoints/ with its inference settings, config, log and curves.

    python scripts/ship_checkpoint.py --run out/ref1 --name selfsrpe_tabletop [--refinement-steps 30] [--pose-shape prior]

Writes checkpoints/NAME.pt (the run's model.pt with ModelConfig.refinement.steps and pose_shape set
as given: the inference settings the results table used) and checkpoints/NAME/ (config.yaml,
log.jsonl, loss_curves.png of the run, and settings.json saying what was changed).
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
    args = parser.parse_args(argv)
    run = Path(args.run)
    model, extra = load_checkpoint(run / "model.pt")
    cfg = model.config
    if args.refinement_steps is not None:
        cfg = dataclasses.replace(cfg, refinement=dataclasses.replace(cfg.refinement, steps=args.refinement_steps))
    if args.pose_shape is not None:
        cfg = dataclasses.replace(cfg, pose_shape=args.pose_shape)
    model.config = cfg
    out = REPO / "checkpoints"
    path = save_checkpoint(model, out / f"{args.name}.pt", {**extra, "shipped_from": str(run)})
    folder = out / args.name
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("config.yaml", "log.jsonl", "loss_curves.png"):
        shutil.copy2(run / name, folder / name)
    (folder / "settings.json").write_text(json.dumps(
        {"run": str(run), "inference_overrides": {"refinement.steps": args.refinement_steps,
                                                  "pose_shape": args.pose_shape}}, indent=1))
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB) and {folder}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
