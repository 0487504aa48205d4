"""Ray backend of ``simgen generate`` (``--backend ray [--address ADDR]``).

Each scene is one Ray task (one CPU, spread over the cluster's nodes); at most ``workers`` run
at a time. A worker process builds one ``SceneGenerator`` (physics client, GL context, uploaded
meshes) on its first task of a run and keeps it for the run's other tasks (a per-process
cache, replaced when a later run in the same Ray session reaches the process). A task whose
worker dies (a node lost, the OOM killer) is retried by Ray; a scene is a pure function of its
index, so a retry gives the same bytes. Workers need nothing of the driver's file system:

- the recipe, the asset pool and the collision shapes (the bytes of the cached V-HACD / hull
  OBJ files the driver made in ``prepare_dataset``) reach them once per run, through the object
  store; a worker writes the shapes into its node's shared temporary cache
  (``node_collision_cache``), so physics loads exactly the driver's decompositions;
- each task returns the bytes of the scene's two ``.npz`` files, encoded on the worker by
  ``simgen.dataset.npz.npz_bytes`` (the encoder ``write_npz`` uses), and the driver writes them
  atomically into its output folder, ground truth first and observation last, as the process
  backend does. The bytes, and so the manifest's checksums, are those of the process backend:
  every scene is a function of (recipe, seed, index) only.

Results arrive in completion order (``ray.wait``); the caller (``generate_dataset``) records each
scene in the manifest as it arrives, so a crash loses only scenes not yet recorded, which
``--resume`` makes again. Workers get ``LP_NUM_THREADS=1`` and ``OMP_NUM_THREADS=1`` (one core
each: Mesa's rasteriser and OpenMP must not oversubscribe) and the driver's
``PYOPENGL_PLATFORM`` (default ``egl``): a local Ray instance inherits them from the driver at
start-up (so its pre-started worker processes serve the tasks at once); on a cluster they come
through the job's ``runtime_env``. A worker's stdout is sent to stderr (PyBullet prints on
import, and Ray forwards workers' stdout to the driver's), so the driver's stdout carries only
its own output.

Addresses: none (start a local Ray instance with ``num_cpus = workers``, stopped at the end),
``auto`` (the cluster this machine belongs to) or ``HOST:PORT`` (the GCS address that
``ray start --head`` prints, port 6379 by default). Ray Client addresses (``ray://``) need the
``ray[client]`` extra, which is not installed; run the driver on a cluster node instead.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import logging
import os
import socket
import tempfile
import time
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

import ray

from simgen.assets.library import AssetPool
from simgen.collision import collision_mesh_path
from simgen.dataset import layout
from simgen.dataset.npz import npz_bytes, write_bytes_atomic
from simgen.recipe import Recipe

#: Environment of every scene worker process (with ``PYOPENGL_PLATFORM``, see ``worker_env_vars``).
WORKER_ENV_VARS = {"LP_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
#: Seconds to wait for a TCP answer from ``--address`` before calling it unreachable (Ray itself
#: would retry for minutes).
CONNECT_TIMEOUT_S = 5.0


class RayBackendError(RuntimeError):
    """Ray cannot be used as asked (names the address or the setting and what to do)."""


def worker_env_vars() -> dict[str, str]:
    """The environment variables every scene worker needs (``WORKER_ENV_VARS`` and the driver's
    ``PYOPENGL_PLATFORM``, default ``egl``)."""
    return dict(WORKER_ENV_VARS, PYOPENGL_PLATFORM=os.environ.get("PYOPENGL_PLATFORM", "egl"))


@contextlib.contextmanager
def _environment(values: dict[str, str]) -> Iterator[None]:
    """``os.environ`` updated with ``values`` inside the block, restored after it."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def check_address(address: str) -> None:
    """Raise ``RayBackendError`` unless ``address`` is ``auto`` or a ``HOST:PORT`` that answers.

    Ray's own connection attempt retries for minutes before failing; this check answers within
    ``CONNECT_TIMEOUT_S`` for a misspelt host, a wrong port or a cluster not started.
    """
    if address == "auto":
        return
    if address.startswith("ray://"):
        raise RayBackendError(
            f"--address {address}: Ray Client addresses (ray://) need the ray[client] extra, which this project does not "
            f"install; run simgen on a node of the cluster and pass its GCS address HOST:PORT (port 6379 by default) or auto")
    host, sep, port_text = address.rpartition(":")
    if not sep or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise RayBackendError(f"--address {address!r}: expected HOST:PORT (the address `ray start --head` prints, "
                              f"e.g. 10.0.0.5:6379) or auto")
    host = host.strip("[]")
    try:
        with socket.create_connection((host, int(port_text)), timeout=CONNECT_TIMEOUT_S):
            pass
    except socket.gaierror as exc:
        raise RayBackendError(f"--address {address}: unknown host {host!r} ({exc.strerror or exc})") from exc
    except OSError as exc:
        reason = "no answer within %.0f s" % CONNECT_TIMEOUT_S if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
        raise RayBackendError(
            f"--address {address}: no Ray cluster answers there ({reason}); start one with `ray start --head` "
            f"on that machine, or leave --address out to run a local Ray instance") from exc


@dataclasses.dataclass
class RaySession:
    """A connection to Ray for one generation run.

    ``owned``: this session started Ray (or connected to ``address``) and shuts it down on
    ``close``; a Ray already initialised by the caller is used as it is and left running.
    ``task_runtime_env``: what the scene tasks must be given (None: their processes already
    have ``worker_env_vars()``, inherited or from the job's ``runtime_env``).
    """

    address: str | None
    owned: bool
    connect_seconds: float
    cluster_cpus: float
    task_runtime_env: dict | None = None

    def close(self) -> None:
        if self.owned and ray.is_initialized():
            ray.shutdown()


def connect(workers: int, address: str | None) -> RaySession:
    """Start a local Ray instance with ``num_cpus=workers`` (``address=None``) or join the cluster
    at ``address`` (``RayBackendError`` when that is impossible); warn when the cluster has fewer
    CPUs than ``workers``."""
    t0 = time.perf_counter()
    if address is not None:
        check_address(address)
    if ray.is_initialized():
        if address is not None:
            raise RayBackendError(f"--address {address}: Ray is already initialised in this process; leave the address "
                                  f"out to use that session, or call ray.shutdown() first")
        session = RaySession(None, False, 0.0, 0.0, {"env_vars": worker_env_vars()})
    else:
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        quiet = {"logging_level": logging.WARNING, "log_to_driver": True}
        if address is None:
            # The raylet and the worker processes it pre-starts inherit this environment;
            # "local": a new instance even where RAY_ADDRESS names a cluster.
            with _environment(worker_env_vars()):
                ray.init(address="local", num_cpus=workers, include_dashboard=False, **quiet)
        else:
            try:
                ray.init(address=address, runtime_env={"env_vars": worker_env_vars()}, **quiet)
            except ConnectionError as exc:
                raise RayBackendError(f"--address {address}: cannot join the Ray cluster there ({exc})") from exc
        session = RaySession(address, True, 0.0, 0.0)
    session.cluster_cpus = float(ray.cluster_resources().get("CPU", 0.0))
    session.connect_seconds = time.perf_counter() - t0
    if workers > session.cluster_cpus:
        where = f"the Ray cluster at {address}" if address else "this Ray session"
        warnings.warn(f"--workers {workers}: {where} has {session.cluster_cpus:g} CPUs now, one per scene task; "
                      f"the other tasks wait for CPUs (or for an autoscaler's nodes)", stacklevel=2)
    return session


#: This process's generator, kept for the tasks of one run: (the run's job key, generator).
_CACHED: tuple[str, object] | None = None


def node_collision_cache() -> Path:
    """The collision cache the workers of this node share: a folder in the node's temporary
    directory, filled from the driver's shapes (file names are content digests, so runs and
    datasets share it safely)."""
    return Path(tempfile.gettempdir()) / f"simgen-ray-{os.getuid()}"


def _generator_for(job: list) -> tuple[object, bool]:
    """The ``SceneGenerator`` of the run ``job`` (``[ref]``) in this worker process, built on
    the first of its tasks here (True) and kept for the others (False)."""
    global _CACHED
    key = job[0].hex()
    if _CACHED is not None and _CACHED[0] == key:
        return _CACHED[1], False
    if _CACHED is not None:  # a later run in the same Ray session: one generator per process
        _CACHED[1].close()
        _CACHED = None
    os.dup2(2, 1)  # this process's stdout (PyBullet's banner, prints) goes to stderr
    spec = ray.get(job[0])
    cache = node_collision_cache()
    folder = cache / "collision"
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in spec["collision_files"].items():
        path = folder / name
        if not path.exists() or path.read_bytes() != data:  # the driver's decomposition, byte for byte
            write_bytes_atomic(path, data)
    from simgen.pipeline import SceneGenerator

    generator = SceneGenerator(spec["recipe"], spec["pool"], spec["seed"], cache, spec["renderer"])
    _CACHED = (key, generator)
    return generator, True


@ray.remote(num_cpus=1, scheduling_strategy="SPREAD")
def _scene_task(job: list, index: int) -> dict:
    """Scene ``index`` of the run ``job``: its statistics and the bytes of its two files.

    ``job`` is ``[ref]``, ``ref`` the object-store copy of ``ship``'s dict, wrapped in a list so
    that it is fetched only when this process has no generator for the run yet.
    """
    generator, fresh = _generator_for(job)
    result = generator.generate(index)
    t0 = time.perf_counter()
    name = f"{layout.scene_name(index)}.npz"
    ground_truth, observation = npz_bytes(result.ground_truth, name=name), npz_bytes(result.observation, name=name)
    stages = dict(result.stage_seconds)
    stages["write"] = time.perf_counter() - t0  # encoding here; the driver adds its write
    worker = {"node": socket.gethostname(), "node_ip": ray.util.get_node_ip_address(), "pid": os.getpid()}
    if fresh:
        from simgen.dataset.manifest import software_versions

        worker["software"] = software_versions()
    return {"index": index, "ground_truth": ground_truth, "observation": observation, "rejections": result.rejections,
            "stage_seconds": stages, "objects": result.num_objects, "observed": result.num_observed, "worker": worker}


def ship(recipe: Recipe, pool: AssetPool, seed: int, cache_dir: Path | None, renderer: str = "pyrender"):
    """Put what every worker needs into the object store, once: recipe, seed, asset pool and
    the bytes of its collision shapes (made by ``prepare_dataset`` in ``cache_dir``, read here).
    Returns ``[ref]``, the argument of ``_scene_task``."""
    collision_files = {}
    for asset in pool.all_assets():
        path = collision_mesh_path(asset, cache_dir, recipe.physics.collision_detail)
        collision_files[path.name] = path.read_bytes()
    spec = {"recipe": recipe, "pool": pool, "seed": seed, "renderer": renderer, "collision_files": collision_files}
    return [ray.put(spec)]


def scene_results(session: RaySession, job: list, out: Path, indices: Sequence[int], workers: int,
                  record: dict | None = None) -> Iterator[dict]:
    """Make the scenes ``indices`` as Ray tasks, at most ``workers`` at a time; write each one's
    files into ``out`` (ground truth, then observation, both atomic); yield its record (the keys
    of ``simgen.generate._scene_task``'s) as it completes (``ray.wait``).

    ``record`` (the run's ``ray`` entry in the manifest) gets ``workers_seen``: the distinct
    worker processes (node, IP, pid), and ``first_scene_seconds``. Warns once per worker whose
    software differs from the driver's (the same seed then need not give the same bytes). The
    first task error is raised here (with the worker's traceback), after the scenes before it
    are written; unfinished tasks are cancelled.
    """
    from simgen.dataset.manifest import software_versions

    mine = software_versions()
    record = {} if record is None else record
    seen = record.setdefault("workers_seen", [])
    options = {} if session.task_runtime_env is None else {"runtime_env": session.task_runtime_env}
    task = _scene_task.options(**options)
    todo = iter(indices)
    pending: list = []
    t_start = time.perf_counter()

    def submit() -> None:
        index = next(todo, None)
        if index is not None:
            pending.append(task.remote(job, index))

    for _ in range(workers):
        submit()
    try:
        while pending:
            (ref,), _ = ray.wait(pending, num_returns=1)
            pending.remove(ref)
            r = ray.get(ref)
            submit()  # before writing: the worker gets its next scene at once
            t0 = time.perf_counter()
            index = r["index"]
            write_bytes_atomic(layout.ground_truth_path(out, index), r["ground_truth"])
            write_bytes_atomic(layout.observation_path(out, index), r["observation"])  # last: marks the scene complete
            stages = r["stage_seconds"]
            stages["write"] += time.perf_counter() - t0
            worker = r["worker"]
            record.setdefault("first_scene_seconds", round(time.perf_counter() - t_start, 3))
            theirs = worker.pop("software", None)
            if worker not in seen:
                seen.append(worker)
            if theirs is not None:
                differ = [f"{k} {theirs.get(k)} vs {mine.get(k)}" for k in sorted(set(mine) | set(theirs))
                          if mine.get(k) != theirs.get(k)]
                if differ:
                    warnings.warn(f"Ray worker {worker['node']} ({worker['node_ip']}, pid {worker['pid']}) runs other "
                                  f"software than the driver ({'; '.join(differ)}); its scenes may differ from a "
                                  f"process-backend run", stacklevel=2)
            yield {
                "index": index,
                "observation_sha256": hashlib.sha256(r["observation"]).hexdigest(),
                "ground_truth_sha256": hashlib.sha256(r["ground_truth"]).hexdigest(),
                "rejections": r["rejections"],
                "stage_seconds": stages,
                "objects": r["objects"],
                "observed": r["observed"],
            }
    finally:
        for ref in pending:  # an error, or the caller stopped early: drop the rest
            ray.cancel(ref)
