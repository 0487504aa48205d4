#!/usr/bin/env python
"""Benchmark of the estimators on one held-out dataset. Prints JSON.

The dataset: the tabletop recipe with the realistic (kinect) depth noise model, generated with
a seed that no test uses (7331), into data/bench_estimators (reused when already complete).
For each estimator: seconds per object and the headline metrics (mean and per category).

    .venv/bin/python scripts/bench_estimators.py [--scenes 20] [--estimators oracle centroid icp]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from selfsrpe.estimators.registry import make_estimator  # noqa: E402
from selfsrpe.evaluation.runner import evaluate_estimator  # noqa: E402
from simgen.generate import generate_dataset  # noqa: E402
from simgen.recipe import load_recipe, validate_recipe  # noqa: E402

HELD_OUT_SEED = 7331


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--estimators", nargs="+", default=["oracle", "centroid", "icp"])
    parser.add_argument("--data", default=str(REPO / "data" / "bench_estimators"))
    args = parser.parse_args()

    recipe = load_recipe(REPO / "scenes" / "tabletop.yaml")
    recipe = validate_recipe(dataclasses.replace(recipe, sensor=dataclasses.replace(recipe.sensor, depth_model="kinect")),
                             "bench_estimators")
    summary = generate_dataset(recipe, args.data, args.scenes, HELD_OUT_SEED, workers=2, resume=True, progress=False)
    results = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, no GPU",
        "dataset": {"path": args.data, "recipe": "tabletop + kinect depth noise", "seed": HELD_OUT_SEED,
                    "scenes": summary.scenes_total},
        "estimators": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.estimators:
            estimator = make_estimator(name, data_dir=args.data)
            m = evaluate_estimator(estimator, args.data, Path(tmp) / name, overlay_scenes=0, progress=False).metrics
            results["estimators"][name] = {
                "seconds_per_object": round(m["seconds_per_object"], 4),
                "objects": m["objects"],
                "mean": {k: round(v, 2) for k, v in m["mean"].items()},
                "per_category": {c: {k: round(v, 2) for k, v in row.items()} for c, row in m["per_category"].items()},
                "median_errors": m["median_errors"],
            }
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
