#!/usr/bin/env python
"""Benchmark of the Self-SRPE network at its DEFAULT ModelConfig on this CPU. Prints JSON.

What is measured (all on the CPU, default torch thread count, reported as ``torch_threads``):

- ``params``: parameters of the inference model, i.e. after ``start_refinement()`` (encoder,
  heads, latent MLP, the locked pretrained ε-network and the control branch); also
  ``params_pretrain`` (before refinement starts) and ``params_trainable_refine`` (those with
  requires_grad during refinement).
- ``train_instances_per_s``: one refinement-phase training step (forward, backward, Adam step) on
  a batch of ``--train-batch`` instances, after 1 warm-up step, averaged over ``--train-steps``.
  The loss is a TIMING STAND-IN with the right compute graph, not the training objective (that
  is a later issue): the ε-loss uses the batch's priors, resampled and jittered, as the canonical
  target x0 (the real target is the instance's canonical shape, which has no ground truth
  here), and the pose loss is the mean over instances of the min over the 60 diagonal
  hypotheses of the squared Chamfer distance between x0 (FPS-subsampled to 64 points) posed by
  each hypothesis and the observed cloud.
- ``scene_infer_s_fast`` / ``scene_infer_s_full``: wall time of ``model.estimate`` on a 6-instance
  "scene" (one instance per category) with the few-step DDIM sampler / the full 100-step DDPM,
  eval mode, after one warm-up fast call; target for fast: ``scene_infer_fast_target_s``.
- ``encoder_s``, ``heads_s``, ``denoiser_step_s``, ``selection_s``: the pieces of the fast path,
  each the median of a few calls under torch.no_grad (``denoiser_step_s`` is one call of the
  refined ε-network; the fast sampler makes ``fast_steps`` of them).
- ``peak_memory_mb``: peak resident set size of the process at the end (ru_maxrss);
  ``peak_memory_mb_before_model``: the same right after imports and input building.

Inputs are synthetic and cheap (no scene generator, no ground-truth files): each instance is
``category_prior(cat, 2048, seed=1)`` as a dense canonical shape, randomly rotated, scaled to
0.1-0.3 m and placed at (±0.2, ±0.2, 0.6-0.9) m; a crude visibility cut keeps the points whose
NOCS position faces the camera; the clouds are subsampled to varied counts (some under
``observed_points``, so padding is exercised). Priors: ``category_prior(cat, 256, seed=0)``.
Untrained (randomly initialised) weights: the timings do not depend on the weights' values.

The machine has 2 cores and torch uses both: any other busy process inflates every timing by a
large factor (OpenMP threads wait for each other). ``cpu_share`` (CPU time over wall time
x cores, per timed section, for this process and for all others) and the load averages say
whether a run was clean; rerun when ``cpu_share.*.other`` is above a few percent.

    .venv/bin/python scripts/bench_model.py [--train-batch 8] [--train-steps 3] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import open3d as o3d  # noqa: E402
import torch  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from selfsrpe.data.batching import InstanceBatch  # noqa: E402
from selfsrpe.model.config import ModelConfig  # noqa: E402
from selfsrpe.model.hypotheses import chamfer_squared, pose_shapes, select_hypotheses  # noqa: E402
from selfsrpe.model.network import SelfSRPE  # noqa: E402
from selfsrpe.model.point_ops import farthest_point_sample, gather_points  # noqa: E402
from simgen.assets.library import category_prior  # noqa: E402

CATEGORIES = ("bottle", "bowl", "camera", "can", "laptop", "mug")
# Points kept per instance after the visibility cut (None: all visible points). Several are
# below the default observed_points (256) so the padding masks are exercised.
POINT_COUNTS = (150, 220, 256, 400, 800, None)
FAST_TARGET_S = 3.0
POSE_POINTS = 64  # x0 points posed per hypothesis in the stand-in pose loss


def log(msg: str) -> None:
    print(f"[bench_model] {msg}", file=sys.stderr, flush=True)


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def make_instance(category: str, dense: np.ndarray, rng: np.random.Generator, count: int | None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """A posed, camera-facing partial cloud (M, 3) in metres, camera frame, and its normals (M, 3)."""
    R = Rotation.random(random_state=rng).as_matrix()
    scale = rng.uniform(0.1, 0.3)
    t = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.6, 0.9)])
    # Crude visibility: keep NOCS points x with x . R^T (-t/|t|) > 0, i.e. whose direction from
    # the instance centre, once rotated into the camera frame, points back towards the camera.
    towards_camera = R.T @ (-t / np.linalg.norm(t))
    visible = dense[dense @ towards_camera > 0.0]
    if count is not None and len(visible) > count:
        visible = visible[rng.choice(len(visible), count, replace=False)]
    points = (scale * visible @ R.T + t).astype(np.float32)
    # Normals: estimated by open3d (PCA over the 16 nearest neighbours of the partial cloud),
    # then oriented towards the camera at the origin, as a depth sensor's normals would be.
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=16))
    pcd.orient_normals_towards_camera_location(np.zeros(3))
    normals = np.asarray(pcd.normals, dtype=np.float32)
    return points, normals


def make_batch(config: ModelConfig, k: int, rng: np.random.Generator, dense: dict, priors: dict
               ) -> tuple[InstanceBatch, list[int]]:
    """K instances cycling over the categories and the point counts; returns the batch and raw counts."""
    clouds, normals, prior_list = [], [], []
    for i in range(k):
        cat = CATEGORIES[i % len(CATEGORIES)]
        pts, nrm = make_instance(cat, dense[cat], rng, POINT_COUNTS[i % len(POINT_COUNTS)])
        clouds.append(pts)
        normals.append(nrm)
        prior_list.append(priors[cat])
    batch = InstanceBatch.from_clouds(clouds, normals, prior_list, num_points=config.observed_points,
                                      rng=np.random.default_rng(0))
    return batch, [len(c) for c in clouds]


def count_params(module: torch.nn.Module, trainable_only: bool = False) -> int:
    # Parameters shared between modules (the refined denoiser wraps the base one) count once.
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


def train_step(model: SelfSRPE, batch: InstanceBatch, optimizer: torch.optim.Optimizer,
               generator: torch.Generator) -> float:
    """Forward + backward + Adam step with the stand-in loss described in the module docstring."""
    b = batch.points.shape[0]
    encoded, c, e = model.encode(batch, generator)
    latent = model.latent_code(encoded)
    hyp = model.hypotheses(encoded, c, e)
    # Stand-in canonical target x0: the priors resampled to shape_points and jittered.
    m = model.config.shape_points
    idx = torch.randint(0, batch.priors.shape[1], (b, m), generator=generator)
    x0 = gather_points(batch.priors, idx) + 0.01 * torch.randn(b, m, 3, generator=generator)
    t = model.schedule.sample_timesteps(b, generator)
    noise = torch.randn(x0.shape, generator=generator)
    x_t = model.schedule.q_sample(x0, t, noise)
    eps_loss = torch.nn.functional.mse_loss(model.epsilon(x_t, t, batch.priors, latent), noise)
    x0_small = gather_points(x0, farthest_point_sample(x0, POSE_POINTS))
    posed = pose_shapes(x0_small, hyp.rotations, hyp.translations, hyp.scales)  # (B, 60, 64, 3), diagonal
    pose_loss = chamfer_squared(posed, batch.points, batch.mask).min(dim=1).values.mean()
    loss = eps_loss + pose_loss
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    return float(loss.detach())


def _busy_cpu_s() -> float | None:
    """CPU seconds all processes have spent busy since boot (/proc/stat), or None off Linux."""
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
    except OSError:
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def _own_cpu_s() -> float:
    t = os.times()
    return t.user + t.system


class Timed:
    """Wall time of a block, plus a contention check: ``own_cpu_share`` is this process's CPU
    time over (wall x cores), ``other_cpu_share`` the CPU time every other process took over the
    same (from /proc/stat). With torch's threads = cores, any other busy process inflates the
    timing far more than its share (every parallel region waits for a preempted thread), so a
    run with ``other_cpu_share`` above a few percent is not clean.
    """

    def __enter__(self) -> "Timed":
        self.wall0, self.own0, self.busy0 = time.perf_counter(), _own_cpu_s(), _busy_cpu_s()
        return self

    def __exit__(self, *exc) -> None:
        self.seconds = time.perf_counter() - self.wall0
        capacity = max(self.seconds * (os.cpu_count() or 1), 1e-9)
        own = _own_cpu_s() - self.own0
        self.own_cpu_share = own / capacity
        busy1 = _busy_cpu_s()
        self.other_cpu_share = None if busy1 is None or self.busy0 is None else \
            max(busy1 - self.busy0 - own, 0.0) / capacity

    def shares(self) -> dict:
        r = lambda v: None if v is None else round(v, 2)  # noqa: E731
        return {"own": r(self.own_cpu_share), "other": r(self.other_cpu_share)}


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--train-batch", type=int, default=8, help="instances per training step")
    parser.add_argument("--train-steps", type=int, default=3, help="timed training steps (after 1 warm-up)")
    parser.add_argument("--piece-repeats", type=int, default=3, help="calls per fast-path piece (median)")
    parser.add_argument("--skip-full", action="store_true", help="skip the 100-step DDPM timing")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--data", help="a simgen dataset: also time the checkpoint (fast sampler) and ICP on the "
                                       "same scenes of it, in this run (scene_speedup_vs_icp)")
    parser.add_argument("--checkpoint", default=str(REPO / "checkpoints" / "selfsrpe_tabletop.pt"),
                        help="trained model for the --data timing (default: the shipped one)")
    parser.add_argument("--scenes", type=int, default=6, help="scenes of --data timed per estimator")
    args = parser.parse_args()
    if args.train_batch < 1 or args.train_steps < 1 or args.piece_repeats < 1:
        parser.error("--train-batch, --train-steps and --piece-repeats must be >= 1")

    torch.manual_seed(args.seed)
    load_start = os.getloadavg()[0]
    config = ModelConfig()
    log("building inputs")
    dense = {cat: category_prior(cat, 2048, seed=1) for cat in CATEGORIES}
    priors = {cat: category_prior(cat, config.prior_points, seed=0) for cat in CATEGORIES}
    rng = np.random.default_rng(args.seed)
    scene, scene_counts = make_batch(config, len(CATEGORIES), rng, dense, priors)
    train_batch, _ = make_batch(config, args.train_batch, rng, dense, priors)
    memory_before_model = peak_rss_mb()

    log("building model")
    model = SelfSRPE(config)
    params_pretrain = count_params(model)
    model.start_refinement()
    params = count_params(model)
    params_trainable = count_params(model, trainable_only=True)

    # --- training throughput (refinement phase) ---
    model.train()
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    gen = torch.Generator().manual_seed(args.seed)
    log(f"training: 1 warm-up step + {args.train_steps} timed steps, batch {args.train_batch}, phase {model.phase}")
    train_step(model, train_batch, optimizer, gen)
    losses = []
    with Timed() as train_timer:
        for i in range(args.train_steps):
            losses.append(train_step(model, train_batch, optimizer, gen))
            log(f"  step {i + 1}/{args.train_steps}: loss {losses[-1]:.4g}")
    train_s = train_timer.seconds / args.train_steps

    # --- scene inference ---
    model.eval()
    log("inference: warm-up fast call")
    with Timed() as cold_timer:
        model.estimate(scene, sampler="fast", generator=torch.Generator().manual_seed(0))
    log("inference: fast (DDIM)")
    with Timed() as fast_timer:
        fast = model.estimate(scene, sampler="fast", generator=torch.Generator().manual_seed(0))
    fast_s = fast_timer.seconds
    full_s, full_shares = None, None
    if not args.skip_full:
        log(f"inference: full ({model.schedule.num_steps}-step DDPM)")
        with Timed() as full_timer:
            model.estimate(scene, sampler="full", generator=torch.Generator().manual_seed(0))
        full_s, full_shares = full_timer.seconds, full_timer.shares()

    # --- the fast path's pieces, as estimate() runs them ---
    log("fast-path pieces")
    with torch.no_grad():
        encoded, centroid, extent = model.encode(scene, torch.Generator().manual_seed(0))
        encoder_s = median_time(lambda: model.encode(scene, torch.Generator().manual_seed(0)), args.piece_repeats)
        heads_s = median_time(lambda: (model.hypotheses(encoded, centroid, extent), model.latent_code(encoded)),
                              args.piece_repeats)
        hyp = model.hypotheses(encoded, centroid, extent)
        latent = model.latent_code(encoded)
        x = fast.shape
        tt = torch.full((x.shape[0],), model.schedule.num_steps // 2, dtype=torch.long)
        denoiser_step_s = median_time(lambda: model.epsilon(x, tt, scene.priors, latent), args.piece_repeats)

        def selection() -> None:
            n = config.selection_points
            shapes, observed, observed_mask = fast.shape, scene.points, scene.mask
            if n:
                shapes = gather_points(shapes, farthest_point_sample(shapes, min(n, shapes.shape[1])))
                keep = farthest_point_sample(scene.points, min(n, scene.points.shape[1]), scene.mask)
                observed, observed_mask = gather_points(scene.points, keep), gather_points(scene.mask, keep)
            select_hypotheses(shapes, hyp.rotations, hyp.translations, hyp.scales, observed, observed_mask,
                              pairing=config.pairing)

        selection_s = median_time(selection, args.piece_repeats)

    enc = config.encoder
    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, no GPU",
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "config": {
            "observed_points": config.observed_points, "prior_points": config.prior_points,
            "shape_points": config.shape_points, "encoder_channels": enc.channels,
            "encoder_stages": len(enc.radii), "latent_channels": enc.latent_channels,
            "encoder_radii": list(enc.radii), "encoder_neighbours": enc.neighbours,
            "denoiser_channels": config.denoiser.channels, "denoiser_radii": list(config.denoiser.radii),
            "denoiser_neighbours": config.denoiser.neighbours, "fast_steps": config.fast_steps,
            "diffusion_steps": model.schedule.num_steps, "pairing": config.pairing,
            "selection_points": config.selection_points, "group_elements": int(hyp.scales.shape[1]),
        },
        "params": params,
        "params_pretrain": params_pretrain,
        "params_trainable_refine": params_trainable,
        "phase": model.phase,
        "train_batch": args.train_batch,
        "train_steps_timed": args.train_steps,
        "train_step_s": round(train_s, 3),
        "train_instances_per_s": round(args.train_batch / train_s, 3),
        "train_loss": "stand-in (priors as x0 + min-over-hypotheses Chamfer), timing only",
        "scene_instances": len(CATEGORIES),
        "scene_point_counts": scene_counts,
        "scene_infer_s_fast": round(fast_s, 3),
        "scene_infer_s_full": None if full_s is None else round(full_s, 3),
        "scene_infer_s_fast_cold": round(cold_timer.seconds, 3),
        "encoder_s": round(encoder_s, 4),
        "heads_s": round(heads_s, 4),
        "denoiser_step_s": round(denoiser_step_s, 4),
        "selection_s": round(selection_s, 4),
        "peak_memory_mb_before_model": round(memory_before_model, 1),
        "peak_memory_mb": round(peak_rss_mb(), 1),
        "scene_infer_fast_target_s": FAST_TARGET_S,
        "meets_target": fast_s <= FAST_TARGET_S,
        # Contention check per timed section (see Timed): this process's and all others' CPU share.
        "cpu_share": {"train": train_timer.shares(), "scene_infer_fast": fast_timer.shares(),
                      "scene_infer_full": full_shares},
        "load_average_1m_start": round(load_start, 2),
        "load_average_1m_end": round(os.getloadavg()[0], 2),
    }
    if args.data:
        result["versus_icp"] = time_against_icp(args.data, args.checkpoint, args.scenes)
        result["scene_speedup_vs_icp"] = result["versus_icp"]["scene_speedup_vs_icp"]
    print(json.dumps(result, indent=1))


def time_against_icp(data: str, checkpoint: str, scenes: int) -> dict:
    """Seconds per scene of the trained model (fast sampler, its own inference settings) and of ICP
    on the same scenes, one after the other in this process; the ratio is what machines agree on."""
    from selfsrpe.estimators.icp import IcpEstimator
    from selfsrpe.estimators.network import NetworkEstimator
    from simgen.dataset.observation_reader import ObservationReader

    reader = ObservationReader(data)
    priors = reader.priors()
    chosen = [reader.scene(i) for i in reader.indices[:scenes]]
    out = {"data": data, "checkpoint": checkpoint, "scenes": len(chosen),
           "objects": int(sum(len(v.instance_ids) for sc in chosen for v in sc.views))}
    for name, estimator in (("network_fast", NetworkEstimator.from_checkpoint(checkpoint, sampler="fast")),
                            ("icp", IcpEstimator())):
        estimator.estimate(chosen[0], priors)  # warm-up (caches, first-call costs)
        with Timed() as timer:
            for scene in chosen:
                estimator.estimate(scene, priors)
        out[f"{name}_s_per_scene"] = round(timer.seconds / len(chosen), 3)
        out[f"{name}_cpu_share"] = timer.shares()
    out["scene_speedup_vs_icp"] = round(out["icp_s_per_scene"] / out["network_fast_s_per_scene"], 3)
    out["target"] = 1.5
    return out


if __name__ == "__main__":
    main()
