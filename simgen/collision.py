"""Collision geometry for physics: convex hull for convex assets, V-HACD decomposition otherwise.

Decompositions are computed once per mesh and cached on disk, keyed by a hash of the NOCS
mesh, of the decomposition settings and of the pybullet version (V-HACD ships inside pybullet,
so a new pybullet may decompose differently), in ``cache_dir`` (default ``$SIMGEN_CACHE`` or
``~/.cache/simgen``). The files hold NOCS-frame geometry; physics scales them by the asset's
metric scale.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import os
import tempfile
from pathlib import Path

import numpy as np
import trimesh

from simgen.assets.base import Asset
from simgen.stdio import silenced_stdout

#: An asset counts as convex when its volume fills this fraction of its convex hull.
CONVEX_VOLUME_RATIO = 0.97
#: V-HACD settings of each collision detail (``PhysicsConfig.collision_detail``).
#:
#: - ``standard``: what every dataset so far was generated with (the recipes' default).
#: - ``fine``: ten times the voxels. Its hulls stick out of the mesh by less: sampled hull surface
#:   outside the mesh, p95, median over the grasp env's 93 concave assets per category
#:   (``scripts/hull_fidelity.py``, 2026-12-18), bottle 7.9 -> 1.2 mm, bowl 9.2 -> 2.6, camera
#:   6.5 -> 3.0, laptop 3.8 -> 1.6, mug 4.8 -> 1.7, can 4.7 -> 4.4 (its one hull fills the recess
#:   of its lid either way). It costs 3-18 s of V-HACD per asset (bowls and mugs the most)
#:   instead of 0.1-2 s, once per cache. The grasping
#:   env uses it (``GraspEnvConfig.collision_detail``): the renderer, the observed clouds and
#:   every estimate come from the mesh, and a hull 8 mm fatter than it is an obstacle nobody saw.
VHACD_PRESETS: dict[str, dict] = {
    "standard": {"resolution": 100000, "concavity": 0.0015, "maxNumVerticesPerCH": 32, "minVolumePerCH": 0.0001},
    "fine": {"resolution": 1000000, "concavity": 0.0015, "maxNumVerticesPerCH": 32, "minVolumePerCH": 0.0001},
}
COLLISION_DETAILS = tuple(VHACD_PRESETS)


def default_cache_dir() -> Path:
    return Path(os.environ.get("SIMGEN_CACHE", Path.home() / ".cache" / "simgen"))


@functools.cache
def pybullet_version() -> str:
    """The installed pybullet's version, which is also the version of its bundled V-HACD."""
    try:
        return importlib.metadata.version("pybullet")
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def vhacd_settings(detail: str) -> dict:
    """The V-HACD settings of collision detail ``detail`` (``VHACD_PRESETS``)."""
    if detail not in VHACD_PRESETS:
        raise ValueError(f"collision detail {detail!r}: unknown; known: {', '.join(COLLISION_DETAILS)}")
    return VHACD_PRESETS[detail]


def mesh_digest(mesh: trimesh.Trimesh, bullet_version: str | None = None, detail: str = "standard") -> str:
    """Cache key of a mesh's collision shape (24 hex digits).

    Hashes the geometry (vertices rounded to float32, faces) and everything that decides what
    shape it gets: the V-HACD settings of ``detail``, the convexity threshold and
    ``bullet_version``, the pybullet version (default: the installed one).
    """
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float32).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(repr(sorted(vhacd_settings(detail).items())).encode())
    h.update(repr(CONVEX_VOLUME_RATIO).encode())
    h.update(f"pybullet {bullet_version or pybullet_version()}".encode())
    return h.hexdigest()[:24]


def is_convex_enough(mesh: trimesh.Trimesh) -> bool:
    return float(mesh.volume) >= CONVEX_VOLUME_RATIO * float(mesh.convex_hull.volume)


def cached_collision_path(asset: Asset, cache_dir: Path | None = None, detail: str = "standard") -> Path:
    """Where ``collision_mesh_path`` keeps the collision OBJ of ``asset`` (it may not exist yet)."""
    return Path(cache_dir or default_cache_dir()) / "collision" / f"{mesh_digest(asset.mesh, detail=detail)}.obj"


def collision_mesh_path(asset: Asset, cache_dir: Path | None = None, detail: str = "standard") -> Path:
    """Path of the cached collision OBJ of ``asset`` (NOCS frame) at collision ``detail``
    (``VHACD_PRESETS``), computing it if missing.

    Convex assets get their convex hull (one part); concave ones a V-HACD decomposition (one
    OBJ object per convex part, which PyBullet loads as a compound of convex hulls). Writes are
    atomic, so concurrent workers never read a partial file.
    """
    import pybullet

    settings = vhacd_settings(detail)
    path = cached_collision_path(asset, cache_dir, detail)
    cache_dir = path.parent
    cache_dir.mkdir(parents=True, exist_ok=True)
    if path.exists():
        return path
    with tempfile.TemporaryDirectory(dir=cache_dir) as tmp:
        tmp_out = Path(tmp) / "out.obj"
        if is_convex_enough(asset.mesh):
            asset.mesh.convex_hull.export(tmp_out)
        else:
            src = Path(tmp) / "in.obj"
            asset.mesh.export(src)
            with silenced_stdout():
                pybullet.vhacd(str(src), str(tmp_out), str(Path(tmp) / "log.txt"), **settings)
            if not tmp_out.exists() or tmp_out.stat().st_size == 0:
                raise RuntimeError(f"V-HACD produced no decomposition for asset {asset.asset_id} ({asset.source})")
        os.replace(tmp_out, path)
    return path
