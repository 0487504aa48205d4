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
VHACD_SETTINGS = {"resolution": 100000, "concavity": 0.0015, "maxNumVerticesPerCH": 32, "minVolumePerCH": 0.0001}


def default_cache_dir() -> Path:
    return Path(os.environ.get("SIMGEN_CACHE", Path.home() / ".cache" / "simgen"))


@functools.cache
def pybullet_version() -> str:
    """The installed pybullet's version, which is also the version of its bundled V-HACD."""
    try:
        return importlib.metadata.version("pybullet")
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def mesh_digest(mesh: trimesh.Trimesh, bullet_version: str | None = None) -> str:
    """Cache key of a mesh's collision shape (24 hex digits).

    Hashes the geometry (vertices rounded to float32, faces) and everything that decides what
    shape it gets: the V-HACD settings, the convexity threshold and ``bullet_version``, the
    pybullet version (default: the installed one).
    """
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float32).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(repr(sorted(VHACD_SETTINGS.items())).encode())
    h.update(repr(CONVEX_VOLUME_RATIO).encode())
    h.update(f"pybullet {bullet_version or pybullet_version()}".encode())
    return h.hexdigest()[:24]


def is_convex_enough(mesh: trimesh.Trimesh) -> bool:
    return float(mesh.volume) >= CONVEX_VOLUME_RATIO * float(mesh.convex_hull.volume)


def cached_collision_path(asset: Asset, cache_dir: Path | None = None) -> Path:
    """Where ``collision_mesh_path`` keeps the collision OBJ of ``asset`` (it may not exist yet)."""
    return Path(cache_dir or default_cache_dir()) / "collision" / f"{mesh_digest(asset.mesh)}.obj"


def collision_mesh_path(asset: Asset, cache_dir: Path | None = None) -> Path:
    """Path of the cached collision OBJ of ``asset`` (NOCS frame), computing it if missing.

    Convex assets get their convex hull (one part); concave ones a V-HACD decomposition (one
    OBJ object per convex part, which PyBullet loads as a compound of convex hulls). Writes are
    atomic, so concurrent workers never read a partial file.
    """
    import pybullet

    path = cached_collision_path(asset, cache_dir)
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
                pybullet.vhacd(str(src), str(tmp_out), str(Path(tmp) / "log.txt"), **VHACD_SETTINGS)
            if not tmp_out.exists() or tmp_out.stat().st_size == 0:
                raise RuntimeError(f"V-HACD produced no decomposition for asset {asset.asset_id} ({asset.source})")
        os.replace(tmp_out, path)
    return path
