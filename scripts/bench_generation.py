#!/usr/bin/env python
"""Benchmark of scene generation on the tabletop recipe (640x480, one view). Prints JSON.

Measures steady-state throughput (workers started and warm, collision cache filled) for one
and two worker processes, the time per stage, and the same pipeline with PyBullet's
ER_TINY_RENDERER in place of pyrender, per rendered view, in the same run.

    .venv/bin/python scripts/bench_generation.py [--scenes 60] [--tiny-scenes 8]
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import multiprocessing
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from simgen import generate  # noqa: E402
from simgen.recipe import load_recipe  # noqa: E402


def _throughput(recipe, pool, seed, out, workers, indices, renderer="pyrender"):
    """Scenes/s over ``indices`` after every worker has made one warm-up scene."""
    stages = collections.Counter()
    if workers == 1:
        generate._init_worker(recipe, pool, seed, None, str(out), renderer=renderer)
        generate._scene_task(10_000)  # warm-up: GL context, meshes uploaded, shapes created
        t0 = time.perf_counter()
        for r in map(generate._scene_task, indices):
            stages.update(r["stage_seconds"])
        seconds = time.perf_counter() - t0
        generate._WORKER[0].close()
        generate._WORKER = None
    else:
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(workers, initializer=generate._init_worker,
                      initargs=(recipe, pool, seed, None, str(out), True, renderer)) as p:
            list(p.map(generate._scene_task, range(20_000, 20_000 + 2 * workers), chunksize=1))  # warm-up
            t0 = time.perf_counter()
            for r in p.imap_unordered(generate._scene_task, indices):
                stages.update(r["stage_seconds"])
            seconds = time.perf_counter() - t0
    n = len(indices)
    return n / seconds, {k: v / n for k, v in stages.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=60, help="scenes per pyrender measurement")
    parser.add_argument("--tiny-scenes", type=int, default=8, help="scenes for the TinyRenderer measurement")
    parser.add_argument("--seed", type=int, default=2024)
    args = parser.parse_args()

    recipe = load_recipe(REPO / "scenes" / "tabletop.yaml")
    recipe = dataclasses.replace(recipe, camera=dataclasses.replace(recipe.camera, width=640, height=480, views=1))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench"
        t0 = time.perf_counter()
        pool = generate.prepare_dataset(out, recipe, args.seed, None, workers=2)
        prepare_s = time.perf_counter() - t0
        (out / "observations").mkdir(exist_ok=True)
        indices = list(range(args.scenes))
        one, stages_one = _throughput(recipe, pool, args.seed, out, 1, indices)
        two, _ = _throughput(recipe, pool, args.seed, out, 2, indices)
        tiny_idx = list(range(args.tiny_scenes))
        _, stages_py = _throughput(recipe, pool, args.seed, out, 1, tiny_idx)
        tiny, stages_tiny = _throughput(recipe, pool, args.seed, out, 1, tiny_idx, renderer="tiny")
    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, no GPU (Mesa llvmpipe via EGL)",
        "recipe": "scenes/tabletop.yaml, 640x480, 1 view",
        "scenes": args.scenes,
        "prepare_dataset_s": round(prepare_s, 2),
        "scenes_per_s_1_worker": round(one, 3),
        "scenes_per_s_2_workers": round(two, 3),
        "speedup_2_workers": round(two / one, 3),
        "stage_ms_per_scene_1_worker": {k: round(v * 1000, 1) for k, v in sorted(stages_one.items())},
        "tiny_renderer_scenes_per_s_1_worker": round(tiny, 3),
        "render_ms_per_scene_pyrender": round(stages_py["render"] * 1000, 1),
        "render_ms_per_scene_tiny_renderer": round(stages_tiny["render"] * 1000, 1),
        # Every scene has one view; its render stage is the main pass plus one pass per object
        # (amodal counts) in both paths, so the ratio of render stages is the ratio per view.
        "view_speedup_vs_tiny_renderer": round(stages_tiny["render"] / stages_py["render"], 2),
        "targets": {"scenes_per_s_1_worker": ">= 4", "speedup_2_workers": ">= 1.6", "view_speedup_vs_tiny_renderer": ">= 5"},
    }
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
