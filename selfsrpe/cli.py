"""Command line: ``selfsrpe evaluate``."""

from __future__ import annotations

import argparse
import sys


def _evaluate(args) -> int:
    from selfsrpe.estimators.registry import make_estimator
    from selfsrpe.evaluation.runner import evaluate_estimator

    estimator = make_estimator(args.estimator, data_dir=args.data, seed=args.seed)
    result = evaluate_estimator(estimator, args.data, args.out, max_scenes=args.max_scenes,
                                overlay_scenes=args.overlays)
    print((result.report_dir / "metrics.md").read_text())
    print(f"report: {result.report_dir}/ (metrics.json, metrics.md, map_curves.png, scene overlays)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="selfsrpe", description="Self-SRPE: estimators and NOCS-protocol evaluation.")
    sub = parser.add_subparsers(dest="command", required=True)
    e = sub.add_parser("evaluate", help="score an estimator on a simgen dataset")
    e.add_argument("--data", required=True, help="simgen dataset folder")
    e.add_argument("--estimator", required=True, help="oracle | centroid | icp | a Self-SRPE checkpoint (.pt) or run folder holding model.pt")
    e.add_argument("--out", required=True, help="report folder")
    e.add_argument("--max-scenes", type=int, help="only the first N scenes")
    e.add_argument("--overlays", type=int, default=3, help="scenes to draw boxes and shapes for")
    e.add_argument("--seed", type=int, default=0, help="seed of randomised estimators")
    e.set_defaults(func=_evaluate)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (FileNotFoundError, ValueError, KeyError, NotImplementedError) as exc:
        print(f"selfsrpe {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
