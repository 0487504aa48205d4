"""Initial object poses before physics: scatter, packed and pile layouts.

All poses are NOCS-to-world (4, 4) rigid transforms of the mesh frame; the metric object is
``s * mesh``. World z is up, the table top is z = 0.
"""

from __future__ import annotations

import numpy as np

from simgen.assets.base import Asset
from simgen.recipe import PlacementConfig
from simgen.transforms import make_transform, random_rotation, rotation_about

#: NOCS y (up) -> world z (up): a quarter turn about x.
NOCS_UP_TO_WORLD_UP = rotation_about(np.array([1.0, 0.0, 0.0]), np.pi / 2)


class PlacementError(RuntimeError):
    """The objects could not be laid out without overlap in the region."""


def _orientation(rng: np.random.Generator, upright: bool) -> np.ndarray:
    if upright:
        return rotation_about(np.array([0.0, 0.0, 1.0]), rng.uniform(0, 2 * np.pi)) @ NOCS_UP_TO_WORLD_UP
    return random_rotation(rng)


def _rotated_bounds(asset: Asset, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = (np.asarray(asset.mesh.vertices) * asset.metric_scale) @ R.T
    return v.min(axis=0), v.max(axis=0)


def place_objects(assets: list[Asset], config: PlacementConfig, rng: np.random.Generator) -> list[np.ndarray]:
    """Draw one NOCS-to-world pose per asset according to ``config.mode``.

    Raises:
        PlacementError: when no overlap-free layout is found (the scene is then re-drawn).
    """
    if config.mode == "pile":
        return _pile(assets, config, rng)
    upright = config.upright or config.mode == "packed"
    poses, centres, radii = [], [], []
    hx, hy = config.region_half_extents
    for asset in assets:
        R = _orientation(rng, upright)
        lo, hi = _rotated_bounds(asset, R)
        radius = 0.5 * float(np.linalg.norm((hi - lo)[:2]))
        offset = -(lo + hi)[:2] / 2  # bounding-box centre -> mesh origin in xy
        for _ in range(400):
            if config.mode == "packed":
                xy = _packed_candidate(centres, radii, radius, config.min_gap, rng)
            else:
                xy = rng.uniform([-hx, -hy], [hx, hy])
            if abs(xy[0]) > hx or abs(xy[1]) > hy:
                continue
            if all(np.linalg.norm(xy - c) >= radius + r + config.min_gap for c, r in zip(centres, radii)):
                break
        else:
            raise PlacementError(f"could not place {asset.asset_id} without overlap in the region")
        centres.append(xy)
        radii.append(radius)
        z = -lo[2] + rng.uniform(*config.drop_height)
        poses.append(make_transform(R, np.r_[xy + offset, z]))
    return poses


def _packed_candidate(centres, radii, radius, gap, rng) -> np.ndarray:
    """A spot touching an already placed object (or the centre for the first one)."""
    if not centres:
        return rng.uniform(-0.02, 0.02, 2)
    k = rng.integers(len(centres))
    angle = rng.uniform(0, 2 * np.pi)
    dist = radii[k] + radius + gap * (1.0 + 0.5 * rng.random())
    return centres[k] + dist * np.array([np.cos(angle), np.sin(angle)])


def _pile(assets: list[Asset], config: PlacementConfig, rng: np.random.Generator) -> list[np.ndarray]:
    """Random orientations stacked in a column over a small area, dropped from height."""
    hx, hy = config.region_half_extents
    spread = np.array([min(hx, 0.08), min(hy, 0.08)])
    poses = []
    z_floor = rng.uniform(*config.drop_height)
    for asset in assets:
        R = random_rotation(rng)
        lo, hi = _rotated_bounds(asset, R)
        xy = rng.uniform(-spread, spread) - (lo + hi)[:2] / 2
        poses.append(make_transform(R, np.r_[xy, z_floor - lo[2]]))
        z_floor += (hi[2] - lo[2]) + config.min_gap
    return poses
