"""User-supplied instance meshes, read from a folder per category.

Layout: ``<root>/<category>/<name>.{obj,ply,glb,stl}`` with ``category`` one of
``simgen.CATEGORIES``; files with other extensions are ignored. Each file becomes one Asset with
``asset_id = "<category>-<name>"``, all faces PART_BODY, empty params and ``source`` = the path.

Orientation: files must already be in the category's canonical orientation (y up, front per
the category convention of ``simgen.assets.families``: mug handle toward +x, laptop hinge along x
at -z, camera lens toward +z). glTF/GLB files are y-up by specification; OBJ/PLY/STL exports
from z-up tools must be rotated before use. Loading only centres the mesh on its bounding box
and scales it to unit diagonal (``to_nocs``), so the file's units do not matter: the metric size
comes from ``metric_scale`` (per category, default ``DEFAULT_METRIC_SCALE``).

Only geometry is kept (simgen renders depth): vertices are merged by position, so seams of UV
maps or normals do not open the surface. A mesh must be a closed volume (physics needs its
mass); a file that cannot be used is an error in strict mode and skipped with a warning in
lenient mode.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import trimesh

from simgen import CATEGORIES
from simgen.assets.base import PART_BODY, Asset, AssetError
from simgen.assets.nocs import to_nocs, validate_mesh

MESH_SUFFIXES: frozenset[str] = frozenset({".obj", ".ply", ".glb", ".stl"})

#: Typical bounding-box diagonal of a real instance per category, metres (e.g. a 0.22 m tall,
#: 0.07 m wide bottle; a 0.16 m bowl 0.07 m deep; a 0.12 m wide camera with its lens; a 0.12 m
#: drink can; a 0.33 m wide laptop, opened; a 0.10 m mug with its handle).
DEFAULT_METRIC_SCALE: dict[str, float] = {
    "bottle": 0.25,
    "bowl": 0.18,
    "camera": 0.15,
    "can": 0.13,
    "laptop": 0.45,
    "mug": 0.13,
}


@dataclasses.dataclass(frozen=True)
class UserMeshLoad:
    """The result of ``load_user_meshes``.

    Attributes:
        assets: usable meshes, NOCS-normalised, in category then file-name order.
        skipped: (path, reason) of each file left out (lenient mode only; empty in strict mode).
    """

    assets: list[Asset]
    skipped: list[tuple[str, str]]


def load_user_meshes(root: str | Path, categories: Sequence[str] | None = None, lenient: bool = False,
                     metric_scale: dict[str, float] | None = None) -> UserMeshLoad:
    """Load the user meshes under ``root`` as assets.

    Args:
        root: folder holding one subfolder per category.
        categories: categories to load (default: every category subfolder present).
        lenient: skip unusable files with a warning instead of raising.
        metric_scale: per-category real bounding-box diagonal in metres, overriding
            ``DEFAULT_METRIC_SCALE`` for the categories given.

    Raises:
        FileNotFoundError: ``root`` does not exist (NotADirectoryError: it is a file).
        ValueError: a subfolder, a requested category or a metric_scale key is not a known
            category, or a metric_scale value is not a positive number.
        AssetError: (strict mode) a file is unusable, naming it and why; (both modes) no usable
            mesh was found under ``root``.
    """
    root = Path(root)
    wanted = _check_categories(categories)
    scales = _metric_scales(metric_scale)
    assets: list[Asset] = []
    skipped: list[tuple[str, str]] = []
    used_ids: dict[str, Path] = {}
    for category, path in _mesh_files(root, wanted):
        try:
            asset = _load_asset(path, category, scales[category], used_ids)
        except AssetError as error:
            if not lenient:
                raise
            reason = str(error).removeprefix(f"{path}: ")
            warnings.warn(f"skipping user mesh {path}: {reason}", stacklevel=2)
            skipped.append((str(path), reason))
            continue
        used_ids[asset.asset_id] = path
        assets.append(asset)
    if not assets:
        raise AssetError(f"{root}: no usable meshes ({len(skipped)} skipped); expected "
                         f"<root>/<category>/*{{{','.join(sorted(MESH_SUFFIXES))}}} with category in {list(CATEGORIES)}")
    return UserMeshLoad(assets=assets, skipped=skipped)


def _check_categories(categories: Sequence[str] | None) -> frozenset[str]:
    """The categories to load; ValueError on an unknown one."""
    if categories is None:
        return frozenset(CATEGORIES)
    unknown = sorted(set(categories) - set(CATEGORIES))
    if unknown:
        raise ValueError(f"unknown categories {unknown}; expected some of {list(CATEGORIES)}")
    return frozenset(categories)


def _metric_scales(overrides: dict[str, float] | None) -> dict[str, float]:
    """DEFAULT_METRIC_SCALE updated with ``overrides``; ValueError naming a bad key or value."""
    scales = dict(DEFAULT_METRIC_SCALE)
    for category, scale in (overrides or {}).items():
        if category not in CATEGORIES:
            raise ValueError(f"metric_scale: unknown category {category!r}; expected one of {list(CATEGORIES)}")
        if isinstance(scale, bool) or not isinstance(scale, numbers.Real) or not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"metric_scale[{category!r}] = {scale!r}: expected a positive diagonal in metres")
        scales[category] = float(scale)
    return scales


def _mesh_files(root: Path, wanted: frozenset[str]) -> list[tuple[str, Path]]:
    """(category, path) of every mesh file to load, sorted; checks the folder layout."""
    if not root.exists():
        raise FileNotFoundError(f"user mesh root {root} does not exist")
    if not root.is_dir():
        raise NotADirectoryError(f"user mesh root {root} is not a folder")
    folders = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    unknown = [p for p in folders if p.name not in CATEGORIES]
    if unknown:
        raise ValueError(f"{unknown[0]}: folder is not a category; expected subfolders named after "
                         f"categories {list(CATEGORIES)}")
    return [(folder.name, path)
            for folder in folders if folder.name in wanted
            for path in sorted(folder.iterdir())
            if path.is_file() and path.suffix.lower() in MESH_SUFFIXES]


def _load_asset(path: Path, category: str, metric_scale: float, used_ids: dict[str, Path]) -> Asset:
    """One file as an asset; AssetError ``"<path>: <reason>"`` when it cannot be used."""
    asset_id = f"{category}-{path.stem}"
    if asset_id in used_ids:
        raise AssetError(f"{path}: duplicate asset id {asset_id!r} (also from {used_ids[asset_id]})")
    mesh = _read_geometry(path)
    validate_mesh(mesh, str(path), require_watertight=True)
    nocs_mesh, _ = to_nocs(mesh)
    return Asset(category=category, asset_id=asset_id, mesh=nocs_mesh,
                 part_labels=np.full(len(nocs_mesh.faces), PART_BODY, dtype=np.int8),
                 metric_scale=metric_scale, params={}, source=str(path))


def _read_geometry(path: Path) -> trimesh.Trimesh:
    """The file's triangles as one mesh with vertices merged by position (a scene is concatenated)."""
    try:
        loaded = trimesh.load(path, force="mesh")
    except Exception as error:  # trimesh raises many types for corrupt files
        raise AssetError(f"{path}: unreadable ({type(error).__name__}: {error})") from error
    if not isinstance(loaded, trimesh.Trimesh):
        raise AssetError(f"{path}: not a triangle mesh (loaded a {type(loaded).__name__})")
    return trimesh.Trimesh(vertices=loaded.vertices, faces=loaded.faces, process=True)
