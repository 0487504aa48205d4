"""User-supplied instance meshes, read from a folder per category.

Layout: ``<root>/<category>/<name>.{obj,ply,glb,stl}`` with ``category`` one of
``simgen.CATEGORIES``; files with other extensions are ignored. Each file becomes one Asset with
``asset_id = "<category>-<name>"``, empty params and ``source`` = the path.

Orientation: files must already be in the category's canonical orientation (y up, front per
the category convention of ``simgen.assets.families``: mug handle toward +x, laptop hinge along x
at -z, camera lens toward +z). glTF/GLB files are y-up by specification; OBJ/PLY/STL exports
from z-up tools must be rotated before use. Loading centres the mesh on its bounding box and
scales it to unit diagonal (``to_nocs``).

Real size (``metric_scale``, the bounding-box diagonal in metres) per ``UserMeshSizeConfig``
(recipe key ``assets.user_mesh_size``): by default each instance draws its own diagonal from
its category's range, so that scale is not a constant of the category; or the file's own size
in a declared unit, optionally jittered. Each instance's draw comes from
``SeedSequence([seed, SIZE_STREAM, name_key(category), name_key(file stem)])``: it depends on
neither the other files nor the other categories.

Part labels: every face is PART_BODY except on mugs, whose handle faces are PART_HANDLE (what
handle visibility is measured on): the part the file names ``handle`` (an OBJ object or group,
a glTF node or mesh, case-insensitive) when it has one, else the faces found by
``simgen.assets.handles.detect_mug_handle``; with ``mug_handle="declared"`` a mug without a
named handle part is an error.

Geometry is merged: vertices are merged by position, so seams of UV maps or normals do not open
the surface. A file's colours are kept per face corner (``Asset.corner_colours``, for the colour
image when the recipe enables it): face colours, vertex colours, or a texture sampled at each
corner's UV (detail finer than a triangle is lost); parts without colours of their own in a file
that has some are mid grey. A mesh must be a closed volume (physics needs its
mass); a file that cannot be used is an error in strict mode and skipped with a warning in
lenient mode.
"""

from __future__ import annotations

import dataclasses
import re
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import trimesh

from simgen import CATEGORIES
from simgen.assets.base import PART_BODY, PART_HANDLE, Asset, AssetError
from simgen.assets.handles import detect_mug_handle
from simgen.assets.nocs import to_nocs, validate_mesh
from simgen.assets.seeds import name_key
from simgen.recipe import USER_MESH_UNITS, USER_MUG_HANDLE_MODES, UserMeshSizeConfig, check_user_mesh_size

MESH_SUFFIXES: frozenset[str] = frozenset({".obj", ".ply", ".glb", ".stl"})

#: Stream tag of the per-instance size draws.
SIZE_STREAM = 0x512E5
#: Plausible real diagonals (metres) of a file read in its declared unit (mode file): outside,
#: the unit is almost certainly wrong (a mug in millimetres read as metres is 150 m across).
PLAUSIBLE_FILE_DIAGONAL = (0.01, 3.0)
#: A part of a file whose node, mesh, object or group name contains this is a declared handle.
HANDLE_PART_NAME = re.compile("handle", re.IGNORECASE)


@dataclasses.dataclass(frozen=True)
class UserMeshLoad:
    """The result of ``load_user_meshes``.

    Attributes:
        assets: usable meshes, NOCS-normalised, in category then file-name order.
        skipped: (path, reason) of each file left out (lenient mode only; empty in strict mode).
        mug_handles: asset id -> how each mug's handle was labelled: ``declared`` (a named part),
            ``detected`` (from the geometry) or ``none`` (no handle found: scored as symmetric).
    """

    assets: list[Asset]
    skipped: list[tuple[str, str]]
    mug_handles: dict[str, str] = dataclasses.field(default_factory=dict)


def load_user_meshes(root: str | Path, *, seed: int, categories: Sequence[str] | None = None,
                     lenient: bool = False, size: UserMeshSizeConfig | None = None,
                     mug_handle: str = "auto") -> UserMeshLoad:
    """Load the user meshes under ``root`` as assets.

    Args:
        root: folder holding one subfolder per category.
        seed: the dataset seed; each instance's size draw comes from it, its category name and
            its file name (see the module docstring).
        categories: categories to load (default: every category subfolder present).
        lenient: skip unusable files with a warning instead of raising.
        size: how real sizes are set (default ``UserMeshSizeConfig()``: a per-instance diagonal
            drawn from the category's range). Checked like the recipe key.
        mug_handle: ``auto`` (a named handle part, else detected) or ``declared`` (a named part
            is required); see the module docstring.

    Raises:
        FileNotFoundError: ``root`` does not exist (NotADirectoryError: it is a file).
        ValueError: a subfolder or a requested category is not a known category, ``size`` or
            ``mug_handle`` is invalid.
        AssetError: (strict mode) a file is unusable, naming it and why (including a size
            implausible in the declared unit, and a mug without its declared handle); (both
            modes) no usable mesh was found under ``root``.
    """
    root = Path(root)
    wanted = _check_categories(categories)
    size = UserMeshSizeConfig() if size is None else size
    check_user_mesh_size(size, "user mesh size")
    if mug_handle not in USER_MUG_HANDLE_MODES:
        raise ValueError(f"mug_handle: unknown mode {mug_handle!r}; accepted: {', '.join(USER_MUG_HANDLE_MODES)}")
    assets: list[Asset] = []
    skipped: list[tuple[str, str]] = []
    handles: dict[str, str] = {}
    used_ids: dict[str, Path] = {}
    for category, path in _mesh_files(root, wanted):
        try:
            asset, handle = _load_asset(path, category, used_ids, size, seed, mug_handle)
        except AssetError as error:
            if not lenient:
                raise
            reason = str(error).removeprefix(f"{path}: ")
            warnings.warn(f"skipping user mesh {path}: {reason}", stacklevel=2)
            skipped.append((str(path), reason))
            continue
        used_ids[asset.asset_id] = path
        assets.append(asset)
        if handle is not None:
            handles[asset.asset_id] = handle
    if not assets:
        raise AssetError(f"{root}: no usable meshes ({len(skipped)} skipped); expected "
                         f"<root>/<category>/*{{{','.join(sorted(MESH_SUFFIXES))}}} with category in {list(CATEGORIES)}")
    without = sorted(a for a, how in handles.items() if how == "none")
    if without:
        warnings.warn(f"{root}: {len(without)} of {len(handles)} user mugs have no handle (none named "
                      f"'handle', none found in the geometry: {', '.join(without[:5])}"
                      f"{', ...' if len(without) > 5 else ''}); they count as symmetric in every view", stacklevel=2)
    return UserMeshLoad(assets=assets, skipped=skipped, mug_handles=handles)


def _check_categories(categories: Sequence[str] | None) -> frozenset[str]:
    """The categories to load; ValueError on an unknown one."""
    if categories is None:
        return frozenset(CATEGORIES)
    unknown = sorted(set(categories) - set(CATEGORIES))
    if unknown:
        raise ValueError(f"unknown categories {unknown}; expected some of {list(CATEGORIES)}")
    return frozenset(categories)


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


def _load_asset(path: Path, category: str, used_ids: dict[str, Path], size: UserMeshSizeConfig, seed: int,
                mug_handle: str) -> tuple[Asset, str | None]:
    """One file as an asset and, for a mug, how its handle was labelled (else None).

    Raises AssetError ``"<path>: <reason>"`` when the file cannot be used.
    """
    asset_id = f"{category}-{path.stem}"
    if asset_id in used_ids:
        raise AssetError(f"{path}: duplicate asset id {asset_id!r} (also from {used_ids[asset_id]})")
    mesh, declared_handle, corner_colours = _read_geometry(path)
    validate_mesh(mesh, str(path), require_watertight=True)
    nocs_mesh, file_diagonal = to_nocs(mesh)
    rng = np.random.default_rng(np.random.SeedSequence([seed, SIZE_STREAM, name_key(category), name_key(path.stem)]))
    metric_scale = _metric_scale(path, category, file_diagonal, size, rng)
    labels = np.full(len(nocs_mesh.faces), PART_BODY, dtype=np.int8)
    handle = None
    if category == "mug":
        if declared_handle.any():
            labels[declared_handle] = PART_HANDLE
            handle = "declared"
        elif mug_handle == "declared":
            raise AssetError(f"{path}: no part named 'handle' (an OBJ object or group, a glTF node or mesh), "
                             f"which assets.user_mug_handle: declared requires of every mug")
        else:
            labels = detect_mug_handle(nocs_mesh)
            handle = "detected" if np.any(labels == PART_HANDLE) else "none"
    return Asset(category=category, asset_id=asset_id, mesh=nocs_mesh, part_labels=labels,
                 metric_scale=metric_scale, params={}, source=str(path), corner_colours=corner_colours), handle


def _metric_scale(path: Path, category: str, file_diagonal: float, size: UserMeshSizeConfig,
                  rng: np.random.Generator) -> float:
    """The instance's real bounding-box diagonal in metres (see UserMeshSizeConfig)."""
    if size.mode == "range":
        lo, hi = size.diagonal_range[category]
        return float(rng.uniform(lo, hi))
    diagonal = file_diagonal * USER_MESH_UNITS[size.unit]
    lo, hi = PLAUSIBLE_FILE_DIAGONAL
    if not lo <= diagonal <= hi:
        raise AssetError(f"{path}: bounding-box diagonal {file_diagonal:.6g} {size.unit} = {diagonal:.6g} m is not a "
                         f"plausible {category} size ({lo}-{hi} m); is assets.user_mesh_size.unit ({size.unit!r}) "
                         f"the unit of this file? Accepted units: {', '.join(USER_MESH_UNITS)}")
    return float(diagonal * rng.uniform(1.0 - size.jitter, 1.0 + size.jitter))


#: Colour of the faces of an uncoloured part in a file whose other parts have colours (sRGB).
UNCOLOURED_PART = (128, 128, 128)


def _corner_colours(part: trimesh.Trimesh) -> np.ndarray | None:
    """(F, 3, 3) uint8 sRGB colours at the corners of the part's faces, or None if it has none."""
    visual = part.visual
    try:
        if visual.kind == "texture":
            visual = visual.to_color()  # the texture (or material colour) sampled at the vertices' UVs
        if visual.kind == "face":
            return np.repeat(np.asarray(visual.face_colors)[:, None, :3], 3, axis=1).astype(np.uint8)
        if visual.kind == "vertex":
            return np.asarray(visual.vertex_colors)[np.asarray(part.faces)][..., :3].astype(np.uint8)
    except Exception:  # a texture trimesh cannot sample (no UVs, unreadable image): no colours
        return None
    return None


def _read_geometry(path: Path) -> tuple[trimesh.Trimesh, np.ndarray, np.ndarray | None]:
    """The file's triangles as one mesh with vertices merged by position, (F,) bool, the
    faces of parts named like a handle (all False when none is), and the (F, 3, 3) uint8 corner
    colours of the faces (None when no part has colours)."""
    # OBJ objects and groups are kept apart so that their names can declare a handle.
    options = {"split_objects": True, "split_groups": True, "group_material": False} if path.suffix.lower() == ".obj" else {}
    try:
        scene = trimesh.load_scene(path, **options)
    except Exception as error:  # trimesh raises many types for corrupt files
        raise AssetError(f"{path}: unreadable ({type(error).__name__}: {error})") from error
    vertices, faces, handle, colours, offset, other = [], [], [], [], 0, None
    # File order of the geometries, then instancing nodes by name: the face order is reproducible.
    instances = [(str(node), name) for name in scene.geometry for node in sorted(scene.graph.geometry_nodes.get(name, ()))]
    for node, geometry_name in instances:
        transform, _ = scene.graph[node]
        geometry = scene.geometry[geometry_name]
        if not isinstance(geometry, trimesh.Trimesh):
            other = type(geometry).__name__
            continue
        part = geometry.copy()
        part.apply_transform(transform)
        vertices.append(np.asarray(part.vertices, dtype=np.float64))
        faces.append(np.asarray(part.faces, dtype=np.int64) + offset)
        named = bool(HANDLE_PART_NAME.search(node) or HANDLE_PART_NAME.search(str(geometry_name)))
        handle.append(np.full(len(part.faces), named))
        colours.append(_corner_colours(part))
        offset += len(part.vertices)
    if not faces:
        if other is not None:
            raise AssetError(f"{path}: not a triangle mesh (loaded a {other})")
        return trimesh.Trimesh(), np.zeros(0, dtype=bool), None
    # process=True merges vertices by position; without validation it keeps every face in order.
    mesh = trimesh.Trimesh(vertices=np.vstack(vertices), faces=np.vstack(faces), process=True)
    handle_faces = np.concatenate(handle)
    if len(mesh.faces) != len(handle_faces):
        raise AssetError(f"{path}: merging vertices by position dropped faces, so named parts cannot be mapped")
    corner_colours = None
    if any(c is not None for c in colours):
        corner_colours = np.concatenate([np.full((len(f), 3, 3), UNCOLOURED_PART, np.uint8) if c is None else c
                                         for c, f in zip(colours, faces)])
    return mesh, handle_faces, corner_colours
