"""Dataset generation: asset pool, priors, ground-truth assets, then scenes in worker processes.

Crash safety: every file is written atomically (temporary file + rename), ground truth first and
observations last. A scene belongs to the dataset once the manifest records it: its checksums
and its statistics arrive in the same atomic manifest update, refreshed as scenes finish, so the
totals always match the scenes on record. ``resume=True`` finishes an interrupted run: it checks
that the recipe and seed match the manifest, verifies the checksums of the scenes it keeps,
and makes the rest (unrecorded scenes and bad ones, which it names). Per-scene seeds make the
output independent of the number of workers and of interruptions.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import multiprocessing
import os
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import trimesh
from tqdm import tqdm

from simgen.assets.library import AssetPool, build_asset_pool, category_prior
from simgen.assets.seeds import name_key
from simgen.collision import cached_collision_path, collision_mesh_path
from simgen.config import as_plain_dict
from simgen.dataset import layout
from simgen.dataset.manifest import (
    FORMAT_VERSION,
    file_sha256,
    read_manifest,
    scene_entry,
    software_versions,
    total_statistics,
    utc_now,
    write_manifest,
)
from simgen.dataset.npz import write_npz
from simgen.dataset.verify import scene_file_problems
from simgen.recipe import Recipe, recipe_from_mapping


#: The manifest is rewritten after a scene once this many seconds have passed since the last
#: update, and at least this many times the last update took: small manifests stay current (a
#: crash loses almost nothing), large ones cost at most about 1/20 of the run.
_MANIFEST_MIN_INTERVAL_S = 0.25
_MANIFEST_COST_FACTOR = 20.0


#: ``generate_dataset(backend=...)``: worker processes on this machine, or Ray tasks.
BACKENDS = ("process", "ray")


class DatasetError(RuntimeError):
    """The output folder cannot be used as asked (names the folder and what to do)."""


@dataclasses.dataclass
class GenerationSummary:
    out: str
    scenes_total: int
    scenes_made: int
    scenes_resumed: int
    seconds: float
    rejections: dict[str, int]
    objects: int
    observed_instances: int
    stage_seconds: dict[str, float]
    bytes_on_disk: int
    #: Kept scenes whose files were missing or failed their checksum, written again.
    scenes_rewritten: list[int] = dataclasses.field(default_factory=list)
    #: The dataset's totals (``manifest["statistics"]``), over every recorded scene of every run.
    totals: dict = dataclasses.field(default_factory=dict)

    @property
    def scenes_per_second(self) -> float:
        return self.scenes_made / self.seconds if self.seconds > 0 else float("nan")

    def text(self) -> str:
        rej = ", ".join(f"{k}: {v}" for k, v in sorted(self.rejections.items())) or "none"
        stages = ", ".join(f"{k} {v / max(self.scenes_made, 1) * 1000:.0f} ms" for k, v in sorted(self.stage_seconds.items()))
        return (
            f"Generated {self.scenes_made} scenes in {self.seconds:.1f} s ({self.scenes_per_second:.2f} scenes/s)"
            + (f", {self.scenes_resumed} already done" if self.scenes_resumed else "")
            + (f", {len(self.scenes_rewritten)} rewritten (bad files: {', '.join(f'scene_{i:06d}' for i in self.scenes_rewritten)})"
               if self.scenes_rewritten else "")
            + f"; {self.scenes_total} scenes in {self.out}. Rejected draws: {rej}. "
            f"Objects placed: {self.objects}, observed instance views: {self.observed_instances}"
            + (f" (dataset: {self.totals.get('objects')} objects, {self.totals.get('observed_instance_views')} observed)"
               if self.scenes_resumed and self.totals else "")
            + ". "
            f"Per scene: {stages or 'n/a'}. Size on disk: {self.bytes_on_disk / 2**20:.1f} MiB."
        )


def _check_writable(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise DatasetError(f"{out}: output folder is not writable ({exc.strerror or exc})") from exc


def _dir_size(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())


def prepare_dataset(out: Path, recipe: Recipe, seed: int, cache_dir: Path | None, workers: int) -> AssetPool:
    """Build the asset pool; write priors and ground-truth assets; warm the collision cache."""
    pool = build_asset_pool(recipe.assets, recipe.objects.categories, seed)
    for sub in (layout.OBSERVATIONS, layout.GROUND_TRUTH, f"{layout.GROUND_TRUTH}/assets", layout.PRIORS):
        (out / sub).mkdir(parents=True, exist_ok=True)
    for category in recipe.objects.categories:
        path = layout.prior_path(out, category)
        if not path.exists():
            prior = category_prior(category, recipe.observation.prior_points, seed=0)
            tmp = path.with_name(f".tmp-{path.name}")
            np.save(tmp, prior)
            os.replace(tmp, path)
    for asset in pool.all_assets():
        path = layout.gt_asset_path(out, asset.asset_id)
        if path.exists():
            continue
        # Seeded by the asset's id, not its place in the pool: other categories don't move it.
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0xD3E5E, name_key(asset.asset_id)]))
        dense, _ = trimesh.sample.sample_surface(asset.mesh, recipe.observation.gt_dense_points, seed=int(rng.integers(2**31)))
        write_npz(
            path,
            {
                "category": np.array(asset.category),
                "vertices": np.asarray(asset.mesh.vertices, dtype=np.float32),
                "faces": np.asarray(asset.mesh.faces, dtype=np.int32),
                "part_labels": asset.part_labels.astype(np.int8),
                "dense_points": np.asarray(dense, dtype=np.float32),
                "metric_scale": np.float32(asset.metric_scale),
                "size": asset.size,
                "params_json": np.array(json.dumps(asset.params, sort_keys=True)),
                "source": np.array(asset.source),
            },
        )
    detail = recipe.physics.collision_detail
    todo = [a for a in pool.all_assets() if not cached_collision_path(a, cache_dir, detail).exists()]  # no pool for a full cache
    if workers > 1 and len(todo) > 1:
        with multiprocessing.get_context("spawn").Pool(workers, initializer=_stdout_to_stderr) as p:
            list(tqdm(p.imap(_collision_task, [(a, cache_dir, detail) for a in todo]), total=len(todo),
                      desc="collision shapes", unit="mesh", leave=False))
    else:
        for a in tqdm(todo, desc="collision shapes", unit="mesh", leave=False):
            collision_mesh_path(a, cache_dir, detail)
    return pool


def _stdout_to_stderr() -> None:
    """Worker processes print nothing on stdout (PyBullet's C code writes there on import),
    so that a caller's stdout (e.g. a benchmark's JSON) stays clean."""
    os.dup2(2, 1)


def _collision_task(args) -> str:
    asset, cache_dir, detail = args
    return str(collision_mesh_path(asset, cache_dir, detail))


# ---- worker side -------------------------------------------------------------------------

_WORKER = None


def _init_worker(recipe: Recipe, pool: AssetPool, seed: int, cache_dir, out: str, single_threaded: bool = False,
                 renderer: str = "pyrender") -> None:
    if single_threaded:  # a pool worker process
        _stdout_to_stderr()
        # One core per worker: keep Mesa's rasteriser and OpenMP (open3d) from oversubscribing.
        os.environ["LP_NUM_THREADS"] = "1"
        os.environ["OMP_NUM_THREADS"] = "1"
    from simgen.pipeline import SceneGenerator

    global _WORKER
    _WORKER = (SceneGenerator(recipe, pool, seed, cache_dir, renderer), Path(out))


def _scene_task(index: int) -> dict:
    generator, out = _WORKER
    result = generator.generate(index)
    t0 = time.perf_counter()
    gt_path, obs_path = layout.ground_truth_path(out, index), layout.observation_path(out, index)
    write_npz(gt_path, result.ground_truth)
    write_npz(obs_path, result.observation)  # last: its presence marks the scene complete
    stages = dict(result.stage_seconds)
    stages["write"] = time.perf_counter() - t0
    return {
        "index": index,
        "observation_sha256": file_sha256(obs_path),
        "ground_truth_sha256": file_sha256(gt_path),
        "rejections": result.rejections,
        "stage_seconds": stages,
        "objects": result.num_objects,
        "observed": result.num_observed,
    }


# ---- orchestration -----------------------------------------------------------------------


def _remove_partial_files(out: Path) -> None:
    for p in out.rglob(".tmp-*"):
        p.unlink()


def _kept_scenes(out: Path, manifest: dict, indices: range, progress: bool) -> tuple[set[int], dict[int, list[str]]]:
    """Scenes of ``indices`` a resume keeps, and those it must write again (index -> problems).

    Kept: recorded in the manifest with both files present and matching its checksums. A bad
    scene loses its manifest entry here, so no manifest ever claims it while it is redone.
    Scenes with files but no entry (finished after a killed run's last manifest update) are
    simply made again: the same seed gives the same bytes.
    """
    kept, bad = set(), {}
    recorded = [i for i in indices if layout.scene_name(i) in manifest["scenes"]]
    for i in tqdm(recorded, desc="checking kept scenes", unit="scene", disable=not progress, leave=False):
        name = layout.scene_name(i)
        problems = scene_file_problems(out, i, manifest["scenes"][name])
        if problems:
            bad[i] = [str(p) for p in problems]
            del manifest["scenes"][name]
            manifest["scene_stage_seconds"].pop(name, None)
        else:
            kept.add(i)
    return kept, bad


def _refresh_statistics(manifest: dict, pool: AssetPool | None = None) -> None:
    """Totals from the per-scene records (and the pool, once known); status from coverage."""
    stats = manifest["statistics"]
    stats.update(total_statistics(manifest))
    if pool is not None:
        stats["asset_pool"] = {c: [a.asset_id for a in v] for c, v in pool.by_category.items()}
        stats["skipped_user_meshes"] = [list(s) for s in pool.skipped]
    complete = all(layout.scene_name(i) in manifest["scenes"] for i in range(manifest["num_scenes"]))
    manifest["status"] = "complete" if complete else "incomplete"


def generate_dataset(
    recipe: Recipe,
    out: str | Path,
    num_scenes: int,
    seed: int,
    workers: int = 1,
    resume: bool = False,
    cache_dir: str | Path | None = None,
    progress: bool = True,
    command: Sequence[str] | None = None,
    backend: str = "process",
    address: str | None = None,
) -> GenerationSummary:
    """Generate ``num_scenes`` scenes of ``recipe`` into ``out`` (see README, "Dataset format").

    ``resume``: complete the dataset in ``out`` (same recipe and seed); the scenes it keeps are
    checked against the manifest's checksums and a bad one is written again, with a warning naming
    its file. ``command``: the command line, recorded in this run's manifest record.
    ``backend``: ``"process"`` (``workers`` processes on this machine) or ``"ray"`` (``workers``
    Ray tasks, one CPU each: a local Ray instance, or the cluster at ``address``; see
    ``simgen.ray_backend``). Both give the same bytes.
    """
    if num_scenes < 1:
        raise ValueError(f"num_scenes must be >= 1, got {num_scenes}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if backend not in BACKENDS:
        raise ValueError(f"backend {backend!r}: accepted {', '.join(BACKENDS)}")
    if address is not None and backend != "ray":
        raise ValueError(f"--address {address}: a Ray cluster address needs --backend ray")
    out = Path(out)
    cache_dir = Path(cache_dir) if cache_dir else None
    manifest_path = out / layout.MANIFEST
    previous: dict = {}
    if manifest_path.exists():
        if not resume:
            raise DatasetError(f"{out}: already holds a dataset; pass --resume to complete it, or choose another --out")
        previous = read_manifest(out)
        if previous["format_version"] != FORMAT_VERSION:
            raise DatasetError(
                f"{manifest_path}: format_version {previous['format_version']} (an older simgen) can be read but not "
                f"resumed, since its statistics were not kept per scene; generate into a new --out"
            )
        if previous["seed"] != seed:
            raise DatasetError(f"{out}: was generated with --seed {previous['seed']}, not {seed}; resume needs the same seed")
        if recipe_from_mapping(previous["recipe"], f"{manifest_path}: recipe") != recipe:
            raise DatasetError(f"{out}: was generated from a different recipe; resume needs the same recipe")
    elif out.exists() and any(out.iterdir()):
        raise DatasetError(f"{out}: folder exists, is not empty and holds no {layout.MANIFEST}; choose an empty or new --out")
    _check_writable(out)
    session = None
    if backend == "ray":  # before anything is written: a bad address leaves the folder as it was
        from simgen import ray_backend

        session = ray_backend.connect(workers, address)
    try:
        return _generate_into(out, recipe, num_scenes, seed, workers, resume, cache_dir, progress, command, previous,
                              backend, address, session)
    finally:
        if session is not None:
            session.close()


def _generate_into(out: Path, recipe: Recipe, num_scenes: int, seed: int, workers: int, resume: bool,
                   cache_dir: Path | None, progress: bool, command: Sequence[str] | None, previous: dict,
                   backend: str, address: str | None, session) -> GenerationSummary:
    """``generate_dataset`` once its arguments and ``out`` are checked (``session``: a
    ``ray_backend.RaySession`` for the Ray backend, else None)."""
    recipe_dict = as_plain_dict(recipe)
    _remove_partial_files(out)

    run = {
        "started": utc_now(),
        "finished": None,  # stays null when the run is killed
        "command": list(command) if command is not None else None,
        "options": {"num_scenes": num_scenes, "seed": seed, "workers": workers, "resume": resume,
                    "cache_dir": str(cache_dir) if cache_dir else None, "backend": backend, "address": address},
        "software": software_versions(),
        "scenes_written": [],
        "scenes_rewritten": {},
    }
    manifest = {
        "format_version": FORMAT_VERSION,
        "recipe": recipe_dict,
        "seed": seed,
        "num_scenes": max(num_scenes, previous.get("num_scenes", 0)),
        "software": previous.get("software", run["software"]),  # the creating run's; see runs[*].software
        "runs": previous.get("runs", []) + [run],
        "status": "incomplete",
        "scenes": previous.get("scenes", {}),
        "scene_stage_seconds": previous.get("scene_stage_seconds", {}),
        "statistics": previous.get("statistics", {}),
    }
    kept, bad = _kept_scenes(out, manifest, range(num_scenes), progress)
    for i, problems in sorted(bad.items()):
        warnings.warn(f"{'; '.join(problems)}; writing {layout.scene_name(i)} again", stacklevel=2)
    run["scenes_rewritten"] = {layout.scene_name(i): problems for i, problems in sorted(bad.items())}
    _refresh_statistics(manifest)
    write_manifest(out, manifest)  # the run is on record before it writes a file
    # Collision shapes are made here on the driver (Ray workers get them from it): local processes.
    pool = prepare_dataset(out, recipe, seed, cache_dir, workers if session is None else min(workers, os.cpu_count() or 1))

    todo = [i for i in range(num_scenes) if i not in kept]
    rejections: collections.Counter = collections.Counter()
    stages: collections.Counter = collections.Counter()
    objects = observed = 0
    t_start = time.perf_counter()
    last_manifest, manifest_cost = t_start, 0.0

    def save() -> None:
        nonlocal last_manifest, manifest_cost
        t0 = time.perf_counter()
        run["scenes_written"].sort()
        _refresh_statistics(manifest, pool)
        write_manifest(out, manifest)
        last_manifest = time.perf_counter()
        manifest_cost = last_manifest - t0

    bar = tqdm(total=len(todo), desc=f"generating {recipe.name}", unit="scene", disable=not progress)
    mp_pool = None
    results = None
    try:
        if session is not None:
            from simgen import ray_backend

            run["ray"] = {"version": ray_backend.ray.__version__, "connect_seconds": round(session.connect_seconds, 3),
                          "cluster_cpus": session.cluster_cpus}
            job = ray_backend.ship(recipe, pool, seed, cache_dir)
            results = ray_backend.scene_results(session, job, out, todo, workers, run["ray"])
        elif workers == 1:
            _init_worker(recipe, pool, seed, cache_dir, str(out))
            results = map(_scene_task, todo)
        else:
            mp_pool = multiprocessing.get_context("spawn").Pool(
                workers, initializer=_init_worker, initargs=(recipe, pool, seed, cache_dir, str(out), True)
            )
            results = mp_pool.imap_unordered(_scene_task, todo)
        for r in results:
            name = layout.scene_name(r["index"])
            manifest["scenes"][name] = scene_entry(
                r["observation_sha256"], r["ground_truth_sha256"], r["objects"], r["observed"], r["rejections"]
            )
            manifest["scene_stage_seconds"][name] = {k: round(float(v), 6) for k, v in sorted(r["stage_seconds"].items())}
            run["scenes_written"].append(r["index"])
            rejections.update(r["rejections"])
            stages.update(r["stage_seconds"])
            objects += r["objects"]
            observed += r["observed"]
            bar.update(1)
            # Keep the manifest fresh: scenes finished since its last update are made again after a crash.
            if time.perf_counter() - last_manifest > max(_MANIFEST_MIN_INTERVAL_S, _MANIFEST_COST_FACTOR * manifest_cost):
                save()
        if mp_pool is not None:
            mp_pool.close()
            mp_pool.join()
        run["finished"] = utc_now()
    except BaseException as exc:
        run["error"] = f"{type(exc).__name__}: {exc}"
        raise
    finally:
        bar.close()
        if mp_pool is not None:
            mp_pool.terminate()
        if session is None and workers == 1 and _WORKER is not None:
            _WORKER[0].close()
            globals()["_WORKER"] = None
        if session is not None and results is not None:
            results.close()  # cancels the Ray tasks still running
        save()  # what was finished stays on record, even when a scene failed
    seconds = time.perf_counter() - t_start
    return GenerationSummary(
        out=str(out),
        scenes_total=len(manifest["scenes"]),
        scenes_made=len(todo),
        scenes_resumed=len(kept),
        seconds=seconds,
        rejections=dict(rejections),
        objects=objects,
        observed_instances=observed,
        stage_seconds=dict(stages),
        bytes_on_disk=_dir_size(out),
        scenes_rewritten=sorted(bad),
        totals=dict(manifest["statistics"]),
    )
