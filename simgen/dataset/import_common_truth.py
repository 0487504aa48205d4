"""Ground-truth helpers shared by the NOCS and BOP importers. Evaluation only: the observation
side (``formats``, ``import_nocs``, ``import_bop``, ``import_common``) never imports this.

An instance's model is brought into the NOCS frame (DESIGN.md: origin at the centre of the tight
bounding box, bounding-box diagonal 1) whatever its file's units, and its dense canonical points
are sampled from that mesh with a generator seeded by the asset id, so they are the same on every
run.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import trimesh

from simgen.dataset.ground_truth_reader import AssetGroundTruth
from simgen.recipe import ObservationConfig

DENSE_POINTS = ObservationConfig.gt_dense_points


def split_similarity(sR: np.ndarray, where: str) -> tuple[np.ndarray, float]:
    """(R (3, 3) in SO(3), s) of a 3x3 block s * R (s > 0); errors name ``where`` when it is not one."""
    sR = np.asarray(sR, dtype=np.float64)
    s = float(np.cbrt(np.linalg.det(sR)))
    if not np.isfinite(s) or s <= 0:
        raise ValueError(f"{where}: rotation block has determinant {np.linalg.det(sR):.3g}; expected s^3 * det(R) > 0")
    u, _, vt = np.linalg.svd(sR / s)
    R = u @ vt
    if np.abs(R - sR / s).max() > 1e-3:
        raise ValueError(f"{where}: rotation block is not a uniformly scaled rotation")
    return R.astype(np.float32), s


def load_mesh(path: Path) -> trimesh.Trimesh:
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: missing model") from None
    except Exception as exc:  # trimesh raises many kinds on a bad file
        raise ValueError(f"{path}: unreadable model ({type(exc).__name__}: {exc})") from exc
    if len(mesh.faces) == 0:
        raise ValueError(f"{path}: model has no faces")
    return mesh


def nocs_asset(mesh: trimesh.Trimesh, asset_id: str, category: str, source: str, dense_points: int = DENSE_POINTS,
               flip_z: bool = False, unit_m: float = 1.0) -> AssetGroundTruth:
    """An ``AssetGroundTruth`` from a model in any units: centred on its bounding box and scaled to a
    unit diagonal (the NOCS frame; already true of a NOCS-frame model, up to float rounding).
    ``flip_z``: NOCS's ``load_mesh(is_flipped=True)`` for CAMERA's ShapeNet models. ``unit_m``: metres
    per model unit (0.001 for BOP's mm), for ``metric_scale`` (the file's diagonal in metres)."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64).copy()
    if flip_z:
        vertices[:, 2] = -vertices[:, 2]
    lo, hi = vertices.min(0), vertices.max(0)
    diagonal = float(np.linalg.norm(hi - lo))
    if diagonal <= 0:
        raise ValueError(f"{source}: model of {asset_id!r} is degenerate (zero extent)")
    vertices = (vertices - (lo + hi) / 2) / diagonal
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if flip_z:
        faces = faces[:, ::-1]  # keep outward normals after the mirror
    canonical = trimesh.Trimesh(vertices, faces, process=False)
    seed = int.from_bytes(hashlib.sha256(asset_id.encode()).digest()[:4], "little")
    dense, _ = trimesh.sample.sample_surface(canonical, dense_points, seed=seed)
    return AssetGroundTruth(
        asset_id=asset_id, category=category, mesh=canonical,
        part_labels=np.zeros(len(faces), dtype=np.int8), dense_points=np.asarray(dense, dtype=np.float32),
        metric_scale=diagonal * unit_m, size=((hi - lo) / diagonal).astype(np.float32), params={}, source=source,
    )
