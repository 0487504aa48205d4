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
    for _ in range(LAYOUT_TRIES):  # new positions for the same objects before giving up on them
        poses = _side_by_side(assets, config, rng)
        if poses is not None:
            return poses
    raise PlacementError(f"could not lay out {len(assets)} objects without overlap in the region")


#: Layout attempts with the same objects, and position draws per object within one attempt.
LAYOUT_TRIES = 10
POSITION_TRIES = 200


def _side_by_side(assets: list[Asset], config: PlacementConfig, rng: np.random.Generator) -> list[np.ndarray] | None:
    """Scatter or packed layout with axis-aligned footprints (after yaw) kept ``min_gap`` apart.

    Larger footprints are placed first (they are the hard ones); returns None on failure.
    """
    upright = config.upright or config.mode == "packed"
    region = np.asarray(config.region_half_extents)
    rotations = [_orientation(rng, upright) for _ in assets]
    bounds = [_rotated_bounds(a, R) for a, R in zip(assets, rotations)]
    half = [0.5 * (hi - lo)[:2] for lo, hi in bounds]
    order = sorted(range(len(assets)), key=lambda i: -float(np.prod(half[i])))
    centres: dict[int, np.ndarray] = {}
    for i in order:
        for _ in range(POSITION_TRIES):
            if config.mode == "packed":
                xy = _packed_candidate(centres, half, i, config.min_gap, rng)
            else:
                xy = rng.uniform(-region, region)
            if np.any(np.abs(xy) > region):
                continue
            if all(np.any(np.abs(xy - c) >= half[i] + half[j] + config.min_gap) for j, c in centres.items()):
                centres[i] = xy
                break
        else:
            return None
    poses = []
    for i, (R, (lo, hi)) in enumerate(zip(rotations, bounds)):
        offset = -(lo + hi)[:2] / 2  # footprint centre -> mesh origin in xy
        z = -lo[2] + rng.uniform(*config.drop_height)
        poses.append(make_transform(R, np.r_[centres[i] + offset, z]))
    return poses


def _packed_candidate(centres: dict, half: list, i: int, gap: float, rng: np.random.Generator) -> np.ndarray:
    """A spot right beside an already placed footprint (near the middle for the first one)."""
    if not centres:
        return rng.uniform(-0.02, 0.02, 2)
    j = list(centres)[int(rng.integers(len(centres)))]
    axis = int(rng.integers(2))
    side = rng.choice([-1.0, 1.0])
    xy = centres[j].copy()
    xy[axis] += side * (half[i][axis] + half[j][axis] + gap * (1.0 + 0.5 * rng.random()))
    xy[1 - axis] += rng.uniform(-1, 1) * (half[i][1 - axis] + half[j][1 - axis]) * 0.5
    return xy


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
