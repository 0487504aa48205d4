"""Normalisation of metric meshes into the NOCS canonical frame, and mesh validation."""

from __future__ import annotations

import numpy as np
import trimesh

from simgen.assets.base import AssetError


def to_nocs(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, float]:
    """Centre a mesh on its bounding-box centre and scale it to unit bounding-box diagonal.

    Args:
        mesh: mesh already oriented in the category frame (y up, front per convention), any units.

    Returns:
        (nocs_mesh, scale): the normalised copy and the original bounding-box diagonal, so that
        ``original = scale * nocs_mesh`` (in the original units).
    """
    lo, hi = mesh.bounds
    diagonal = float(np.linalg.norm(hi - lo))
    if not np.isfinite(diagonal) or diagonal <= 0.0:
        raise AssetError(f"degenerate mesh: bounding-box diagonal is {diagonal}")
    centred = mesh.copy()
    centred.apply_translation(-(lo + hi) / 2.0)
    centred.apply_scale(1.0 / diagonal)
    return centred, diagonal


def validate_mesh(mesh: trimesh.Trimesh, source: str, require_watertight: bool = True) -> None:
    """Raise AssetError naming ``source`` when the mesh is empty, degenerate or not watertight.

    ``require_watertight`` is for meshes that physics needs a volume of (mass, inertia,
    convex decomposition).
    """
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise AssetError(f"{source}: empty mesh (no faces)")
    if not np.all(np.isfinite(mesh.vertices)):
        raise AssetError(f"{source}: non-finite vertex coordinates")
    extents = mesh.extents
    if np.min(extents) <= 1e-9 * max(float(np.max(extents)), 1e-12):
        raise AssetError(f"{source}: degenerate mesh (flat: extents {np.round(extents, 6).tolist()})")
    if float(mesh.area) <= 0.0:
        raise AssetError(f"{source}: degenerate mesh (zero surface area)")
    if require_watertight:
        if not mesh.is_watertight:
            raise AssetError(f"{source}: not watertight (open edges or non-manifold); physics needs a closed volume")
        if not mesh.is_winding_consistent:
            raise AssetError(f"{source}: inconsistent winding (some faces point inward); physics needs a closed volume")
        if mesh.volume <= 0.0:
            raise AssetError(f"{source}: non-positive volume {mesh.volume:.3g} (inverted or inconsistent winding)")
