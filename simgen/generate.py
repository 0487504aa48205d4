"""Dataset generation: asset pool, priors, ground-truth assets, then scenes in worker processes.

Crash safety: every scene file is written atomically (temporary file + rename), ground truth
first and observations last, so a scene counts as done exactly when its observation file exists
next to its ground truth. ``resume=True`` finishes an interrupted run: it checks that the
recipe and seed match the manifest and makes only the missing scenes. Per-scene seeds make the
output independent of the number of workers.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import multiprocessing
import os
import time
from pathlib import Path

import numpy as np
import trimesh
from tqdm import tqdm

from simgen.assets.library import AssetPool, build_asset_pool, category_prior
from simgen.collision import collision_mesh_path
from simgen.config import as_plain_dict
from simgen.dataset import layout
from simgen.dataset.manifest import FORMAT_VERSION, file_sha256, read_manifest, software_versions, write_manifest
from simgen.dataset.npz import write_npz
from simgen.recipe import Recipe, recipe_from_mapping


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

    @property
    def scenes_per_second(self) -> float:
        return self.scenes_made / self.seconds if self.seconds > 0 else float("nan")

    def text(self) -> str:
        rej = ", ".join(f"{k}: {v}" for k, v in sorted(self.rejections.items())) or "none"
        stages = ", ".join(f"{k} {v / max(self.scenes_made, 1) * 1000:.0f} ms" for k, v in sorted(self.stage_seconds.items()))
        return (
            f"Generated {self.scenes_made} scenes in {self.seconds:.1f} s ({self.scenes_per_second:.2f} scenes/s)"
            + (f", {self.scenes_resumed} already done" if self.scenes_resumed else "")
            + f"; {self.scenes_total} scenes in {self.out}. Rejected draws: {rej}. "
            f"Objects placed: {self.objects}, observed instance views: {self.observed_instances}. "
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
    for k, asset in enumerate(pool.all_assets()):
        path = layout.gt_asset_path(out, asset.asset_id)
        if path.exists():
            continue
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0xD3E5E, k]))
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
    todo = pool.all_assets()
    if workers > 1 and len(todo) > 1:
        with multiprocessing.get_context("spawn").Pool(workers, initializer=_stdout_to_stderr) as p:
            list(tqdm(p.imap(_collision_task, [(a, cache_dir) for a in todo]), total=len(todo), desc="collision shapes", unit="mesh", leave=False))
    else:
        for a in tqdm(todo, desc="collision shapes", unit="mesh", leave=False):
            collision_mesh_path(a, cache_dir)
    return pool


def _stdout_to_stderr() -> None:
    """Worker processes print nothing on stdout (PyBullet's C code writes there on import),
    so that a caller's stdout (e.g. a benchmark's JSON) stays clean."""
    os.dup2(2, 1)


def _collision_task(args) -> str:
    asset, cache_dir = args
    return str(collision_mesh_path(asset, cache_dir))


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


def completed_scenes(out: Path) -> set[int]:
    """Indices whose observation and ground-truth files both exist (temporary files ignored)."""
    done = set()
    for p in (out / layout.OBSERVATIONS).glob("scene_*.npz"):
        i = layout.scene_index(p.name)
        if layout.ground_truth_path(out, i).exists():
            done.add(i)
    return done


def _remove_partial_files(out: Path) -> None:
    for p in out.rglob(".tmp-*"):
        p.unlink()


def generate_dataset(
    recipe: Recipe,
    out: str | Path,
    num_scenes: int,
    seed: int,
    workers: int = 1,
    resume: bool = False,
    cache_dir: str | Path | None = None,
    progress: bool = True,
) -> GenerationSummary:
    """Generate ``num_scenes`` scenes of ``recipe`` into ``out`` (see README, "Dataset format")."""
    if num_scenes < 1:
        raise ValueError(f"num_scenes must be >= 1, got {num_scenes}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    out = Path(out)
    cache_dir = Path(cache_dir) if cache_dir else None
    recipe_dict = as_plain_dict(recipe)
    manifest_path = out / layout.MANIFEST
    previous: dict = {}
    if manifest_path.exists():
        if not resume:
            raise DatasetError(f"{out}: already holds a dataset; pass --resume to complete it, or choose another --out")
        previous = read_manifest(out)
        if previous["seed"] != seed:
            raise DatasetError(f"{out}: was generated with --seed {previous['seed']}, not {seed}; resume needs the same seed")
        if recipe_from_mapping(previous["recipe"], f"{manifest_path}: recipe") != recipe:
            raise DatasetError(f"{out}: was generated from a different recipe; resume needs the same recipe")
    elif out.exists() and any(out.iterdir()):
        raise DatasetError(f"{out}: folder exists, is not empty and holds no {layout.MANIFEST}; choose an empty or new --out")
    _check_writable(out)
    _remove_partial_files(out)

    manifest = {
        "format_version": FORMAT_VERSION,
        "recipe": recipe_dict,
        "seed": seed,
        "num_scenes": max(num_scenes, previous.get("num_scenes", 0)),
        "software": software_versions(),
        "status": "incomplete",
        "scenes": previous.get("scenes", {}),
        "statistics": previous.get("statistics", {}),
    }
    write_manifest(out, manifest)
    pool = prepare_dataset(out, recipe, seed, cache_dir, workers)

    done = completed_scenes(out)
    todo = [i for i in range(num_scenes) if i not in done]
    rejections: collections.Counter = collections.Counter()
    stages: collections.Counter = collections.Counter()
    objects = observed = 0
    t_start = time.perf_counter()
    last_manifest = t_start
    bar = tqdm(total=len(todo), desc=f"generating {recipe.name}", unit="scene", disable=not progress)
    try:
        if workers == 1:
            _init_worker(recipe, pool, seed, cache_dir, str(out))
            results = map(_scene_task, todo)
            mp_pool = None
        else:
            mp_pool = multiprocessing.get_context("spawn").Pool(
                workers, initializer=_init_worker, initargs=(recipe, pool, seed, cache_dir, str(out), True)
            )
            results = mp_pool.imap_unordered(_scene_task, todo)
        for r in results:
            manifest["scenes"][layout.scene_name(r["index"])] = {
                "observation_sha256": r["observation_sha256"],
                "ground_truth_sha256": r["ground_truth_sha256"],
            }
            rejections.update(r["rejections"])
            stages.update(r["stage_seconds"])
            objects += r["objects"]
            observed += r["observed"]
            bar.update(1)
            if time.perf_counter() - last_manifest > 10.0:  # keep the manifest fresh on long runs
                write_manifest(out, manifest)
                last_manifest = time.perf_counter()
        if mp_pool is not None:
            mp_pool.close()
            mp_pool.join()
    finally:
        bar.close()
        if workers == 1 and _WORKER is not None:
            _WORKER[0].close()
            globals()["_WORKER"] = None
    seconds = time.perf_counter() - t_start

    # Scenes finished by an interrupted earlier run have no checksum yet: compute from the files.
    for i in range(num_scenes):
        name = layout.scene_name(i)
        if name not in manifest["scenes"]:
            manifest["scenes"][name] = {
                "observation_sha256": file_sha256(layout.observation_path(out, i)),
                "ground_truth_sha256": file_sha256(layout.ground_truth_path(out, i)),
            }
    stats = manifest["statistics"]
    for key, value in rejections.items():
        stats.setdefault("rejections", {})[key] = stats.get("rejections", {}).get(key, 0) + value
    stats["objects"] = stats.get("objects", 0) + objects
    stats["observed_instance_views"] = stats.get("observed_instance_views", 0) + observed
    stats["asset_pool"] = {c: [a.asset_id for a in v] for c, v in pool.by_category.items()}
    stats["skipped_user_meshes"] = [list(s) for s in pool.skipped]
    manifest["status"] = "complete" if len(manifest["scenes"]) >= manifest["num_scenes"] else "incomplete"
    write_manifest(out, manifest)
    return GenerationSummary(
        out=str(out),
        scenes_total=len(manifest["scenes"]),
        scenes_made=len(todo),
        scenes_resumed=len(done & set(range(num_scenes))),
        seconds=seconds,
        rejections=dict(rejections),
        objects=objects,
        observed_instances=observed,
        stage_seconds=dict(stages),
        bytes_on_disk=_dir_size(out),
    )
