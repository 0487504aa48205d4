#!/usr/bin/env python
"""Benchmark of scene generation on the tabletop recipe (640x480, one view). Prints JSON.

Measures steady-state throughput (workers started and warm, collision cache filled) for one
and two worker processes, the time per stage, and the same pipeline with PyBullet's
ER_TINY_RENDERER in place of pyrender, per rendered view, in the same run.

Render cost (``render_cost``): on the same settled scenes and cameras, one bare depth pass
(``DepthRenderer.render`` without amodal counts or colour), the render stage as the pipeline runs
it without colour and with colour (the recipe's appearance, enabled), and the former stage that
rendered every object alone at full resolution for its amodal count (``amodal_method="exact"``),
each the best of ``--repeats`` runs per scene; and the visible-fraction error of the ray-cast
amodal counts against that exact method.

    .venv/bin/python scripts/bench_generation.py [--scenes 60] [--tiny-scenes 8] [--cost-scenes 20] [--ray]

``--ray`` adds ``ray_backend``: the Ray backend's throughput for 1 and 2 workers on the same
scenes, timed alternately with the process backend, and Ray's start-up times.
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

import numpy as np  # noqa: E402

from simgen import generate  # noqa: E402
from simgen.appearance import appearance_rng, draw_appearance  # noqa: E402
from simgen.camera import sample_camera_to_world  # noqa: E402
from simgen.pipeline import SceneGenerator, scene_rng  # noqa: E402
from simgen.recipe import load_recipe  # noqa: E402


def with_colour(recipe, enabled: bool):
    """The recipe with its appearance section switched on or off (the rest of it as given)."""
    return dataclasses.replace(recipe, appearance=dataclasses.replace(recipe.appearance, enabled=enabled))


def _render_cost(recipe, pool, seed, indices, repeats):
    """Render-stage milliseconds per view (sums over the scenes of the best of ``repeats``) and the
    visible-fraction error of the ray-cast amodal counts against full-resolution passes per object."""
    gen = SceneGenerator(with_colour(recipe, True), pool, seed)
    cam = recipe.camera
    totals, cpu = collections.Counter(), collections.Counter()
    errors, pixel_errors = [], []
    try:
        for index in indices:
            rng = scene_rng(seed, index)
            scene = gen.settle_scene(index, rng, collections.Counter())
            pose = sample_camera_to_world(rng, cam.distance, cam.elevation, cam.azimuth, cam.look_at_jitter, np.zeros(3))
            appearance = draw_appearance(recipe.appearance, scene, appearance_rng(seed, index))
            r = gen.renderer

            def fresh(**kw):  # as in the pipeline, whose one view per scene builds the ray-casting scenes
                r._ray_key = None
                return r.render(scene, pose, **kw)

            runs = {"bare_depth_pass": lambda: r.render(scene, pose),
                    "render_stage_without_colour": lambda: fresh(amodal=True),
                    "render_stage_with_colour": lambda: fresh(amodal=True, appearance=appearance),
                    "render_stage_exact_amodal": lambda: r.render(scene, pose, amodal=True, amodal_method="exact")}
            views = {}
            for name, run in runs.items():
                best, best_cpu = float("inf"), float("inf")
                for _ in range(repeats):
                    t0, c0 = time.perf_counter(), time.process_time()
                    views[name] = run()
                    best, best_cpu = min(best, time.perf_counter() - t0), min(best_cpu, time.process_time() - c0)
                totals[name] += best
                cpu[name] += best_cpu
            fast, exact = views["render_stage_without_colour"], views["render_stage_exact_amodal"]
            visible = np.bincount(exact.instance_ids.ravel(), minlength=256)
            for inst, count in exact.amodal_pixels.items():
                if count:
                    errors.append(abs(min(1.0, visible[inst] / fast.amodal_pixels[inst]) - min(1.0, visible[inst] / count))
                                  if fast.amodal_pixels[inst] else 1.0)
                    pixel_errors.append(abs(fast.amodal_pixels[inst] - count))
    finally:
        gen.close()
    n = len(indices)
    ms = {k: round(v / n * 1000, 2) for k, v in totals.items()}
    ms.update({f"cpu_{k}": round(v / n * 1000, 2) for k, v in cpu.items()})
    return ms, {
        "instances": len(errors),
        "visible_fraction_max_abs_error": float(np.max(errors)) if errors else 0.0,
        "visible_fraction_mean_abs_error": float(np.mean(errors)) if errors else 0.0,
        "amodal_pixels_max_abs_error": int(np.max(pixel_errors)) if pixel_errors else 0,
        "instances_with_any_pixel_error": int(np.count_nonzero(pixel_errors)),
    }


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


def _ray_throughput(recipe, pool, seed, out, indices, rounds: int = 3) -> dict:
    """``--ray``: scenes/s of the Ray backend for 1 and 2 workers over ``indices``, steady state,
    on one local Ray instance with 2 CPUs, next to the process backend on the same scenes.

    The two backends are timed alternately, ``rounds`` times each (process 1, Ray 1, process 2,
    Ray 2, ...), and each rate is the total over its rounds: on a shared machine the load moves
    between measurements taken minutes apart. Ray tasks return the files' bytes and the driver
    writes them, as ``simgen generate --backend ray`` does. Every Ray worker process first makes
    warm-up scenes (its generator is then built and cached). Also times Ray's start-up: the
    local instance (``ray.init``) and the first scene of fresh workers (imports, generator, one
    scene).
    """
    from simgen import ray_backend

    t0 = time.perf_counter()
    session = ray_backend.connect(2, None)
    start_s = time.perf_counter() - t0
    seconds = collections.Counter()
    try:
        job = ray_backend.ship(recipe, pool, seed, None)
        record: dict = {}
        list(ray_backend.scene_results(session, job, out, range(30_000, 30_004), 2, record))  # warm-up, both processes
        for _ in range(rounds):
            for workers in (1, 2):
                rate, _ = _throughput(recipe, pool, seed, out, workers, indices)
                seconds["process", workers] += len(indices) / rate
                t0 = time.perf_counter()
                n = sum(1 for _ in ray_backend.scene_results(session, job, out, indices, workers))
                seconds["ray", workers] += time.perf_counter() - t0
                assert n == len(indices)
    finally:
        session.close()
    rate = {key: rounds * len(indices) / s for key, s in seconds.items()}
    return {
        "scenes": len(indices),
        "rounds": rounds,
        "scenes_per_s_1_worker": round(rate["ray", 1], 3),
        "scenes_per_s_2_workers": round(rate["ray", 2], 3),
        "speedup_2_workers": round(rate["ray", 2] / rate["ray", 1], 3),
        "process_backend_scenes_per_s_1_worker": round(rate["process", 1], 3),
        "process_backend_scenes_per_s_2_workers": round(rate["process", 2], 3),
        "over_process_backend_1_worker": round(rate["ray", 1] / rate["process", 1], 3),
        "over_process_backend_2_workers": round(rate["ray", 2] / rate["process", 2], 3),
        "ray_init_s": round(start_s, 2),
        "first_scene_of_fresh_workers_s": record["first_scene_seconds"],
        "worker_processes": len(record["workers_seen"]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=60, help="scenes per pyrender measurement")
    parser.add_argument("--tiny-scenes", type=int, default=8, help="scenes for the TinyRenderer measurement")
    parser.add_argument("--cost-scenes", type=int, default=20, help="scenes for the render-cost measurement")
    parser.add_argument("--repeats", type=int, default=3, help="runs per scene in the render-cost measurement (best kept)")
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--ray", action="store_true", help="also time the Ray backend (1 and 2 workers) on the same scenes")
    parser.add_argument("--ray-rounds", type=int, default=3, help="--ray: alternate rounds of each backend")
    args = parser.parse_args()
    load_before = os.getloadavg()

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
        _, stages_py = _throughput(with_colour(recipe, False), pool, args.seed, out, 1, tiny_idx)
        colour_rate, stages_colour = _throughput(with_colour(recipe, True), pool, args.seed, out, 1, tiny_idx)
        tiny, stages_tiny = _throughput(with_colour(recipe, False), pool, args.seed, out, 1, tiny_idx, renderer="tiny")
        cost_ms, amodal_accuracy = _render_cost(recipe, pool, args.seed, list(range(args.cost_scenes)), args.repeats)
        ray_result = _ray_throughput(recipe, pool, args.seed, out, indices, args.ray_rounds) if args.ray else None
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
        "render_ms_per_scene_pyrender_with_colour": round(stages_colour["render"] * 1000, 1),
        "scenes_per_s_1_worker_with_colour": round(colour_rate, 3),
        "render_ms_per_scene_tiny_renderer": round(stages_tiny["render"] * 1000, 1),
        # Every scene has one view. The pyrender render stage is one pass (amodal counts by ray
        # casting, colour shaded from the pass); the TinyRenderer one is the main pass plus one
        # pass per object (amodal counts). The ratio of render stages is the ratio per view.
        "view_speedup_vs_tiny_renderer": round(stages_tiny["render"] / stages_py["render"], 2),
        "view_speedup_vs_tiny_renderer_with_colour": round(stages_tiny["render"] / stages_colour["render"], 2),
        "render_cost": {
            "scenes": args.cost_scenes,
            "ms_per_view": cost_ms,
            "render_stage_with_colour_over_bare_pass": round(cost_ms["render_stage_with_colour"] / cost_ms["bare_depth_pass"], 3),
            "render_stage_without_colour_over_bare_pass": round(cost_ms["render_stage_without_colour"] / cost_ms["bare_depth_pass"], 3),
            "colour_cost_over_bare_pass": round((cost_ms["render_stage_with_colour"] - cost_ms["render_stage_without_colour"])
                                                / cost_ms["bare_depth_pass"], 3),
            "exact_amodal_stage_over_bare_pass": round(cost_ms["render_stage_exact_amodal"] / cost_ms["bare_depth_pass"], 3),
            # process CPU time (all threads), steadier than wall time on a shared machine
            "cpu_render_stage_with_colour_over_bare_pass": round(cost_ms["cpu_render_stage_with_colour"]
                                                                 / cost_ms["cpu_bare_depth_pass"], 3),
            "ray_cast_amodal_accuracy": amodal_accuracy,
        },
        "load_average_1_5_15_min": {"before": [round(x, 2) for x in load_before],
                                    "after": [round(x, 2) for x in os.getloadavg()]},
        "targets": {"scenes_per_s_1_worker": ">= 4", "speedup_2_workers": ">= 1.6",
                    "view_speedup_vs_tiny_renderer_with_colour": ">= 8",
                    "render_stage_with_colour_over_bare_pass": "<= 2"},
    }
    if ray_result is not None:
        result["ray_backend"] = ray_result
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
