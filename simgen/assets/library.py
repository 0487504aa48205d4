"""The asset pool of a dataset and the category shape priors.

A dataset draws ``instances_per_category`` procedural shapes per category once, from its own
seed, or loads a user mesh folder; scenes then sample instances from this pool (as NOCS/CAMERA
draw from ShapeNet). Category priors come from the procedural family alone (its central
parameters), never from the instances placed in scenes.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

from simgen.assets.base import Asset
from simgen.assets.families import FAMILIES, make_procedural_asset
from simgen.assets.seeds import name_key
from simgen.assets.user_meshes import load_user_meshes
from simgen.recipe import AssetsConfig

#: Stream tag of the procedural pool draws (keeps them apart from other streams of the same seed).
POOL_STREAM = 0xA55E7


@dataclasses.dataclass
class AssetPool:
    """Assets by category, in a fixed order (so that seeds index them reproducibly)."""

    by_category: dict[str, list[Asset]]
    skipped: list[tuple[str, str]] = dataclasses.field(default_factory=list)
    #: User mugs only: asset id -> ``declared``, ``detected`` or ``none`` (how the handle was labelled).
    mug_handles: dict[str, str] = dataclasses.field(default_factory=dict)

    def all_assets(self) -> list[Asset]:
        return [a for c in sorted(self.by_category) for a in self.by_category[c]]

    def get(self, asset_id: str) -> Asset:
        for a in self.all_assets():
            if a.asset_id == asset_id:
                return a
        raise KeyError(f"asset {asset_id!r} is not in the pool")


def build_asset_pool(config: AssetsConfig, categories: tuple[str, ...], seed: int) -> AssetPool:
    """Build the pool for ``categories``: procedural draws from ``seed`` or a user mesh folder.

    Each procedural instance has its own stream (``instance_rng``), so a category's assets
    depend only on the seed, the category name and the instance index; so do user meshes'
    size draws (seed, category name, file name; see ``simgen.assets.user_meshes``).
    """
    if config.source == "folder":
        loaded = load_user_meshes(config.user_mesh_root, seed=seed, categories=categories, lenient=config.lenient,
                                  size=config.user_mesh_size, mug_handle=config.user_mug_handle)
        by_cat: dict[str, list[Asset]] = {c: [] for c in categories}
        for a in loaded.assets:
            by_cat[a.category].append(a)
        missing = [c for c, v in by_cat.items() if not v]
        if missing:
            raise ValueError(
                f"{config.user_mesh_root}: no usable meshes for categories {missing} that the recipe asks for"
            )
        return AssetPool({c: sorted(v, key=lambda a: a.asset_id) for c, v in by_cat.items()}, loaded.skipped,
                         loaded.mug_handles)
    by_cat = {}
    for category in categories:
        family = FAMILIES[category]
        by_cat[category] = [
            make_procedural_asset(category, family.sample_params(instance_rng(seed, category, k)), f"{category}-{k:04d}")
            for k in range(config.instances_per_category)
        ]
    return AssetPool(by_cat)


def instance_rng(seed: int, category: str, index: int) -> np.random.Generator:
    """The generator of procedural instance ``index`` of ``category`` in a dataset of ``seed``.

    Keyed by the category's name and the instance index, never by a position in the recipe's
    category list: an instance does not change when other categories are listed, reordered or
    left out, nor when ``instances_per_category`` grows.
    """
    return np.random.default_rng(np.random.SeedSequence([seed, POOL_STREAM, name_key(category), index]))


def farthest_point_sample(points: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """Indices (count,) of a farthest-point subset of (N, 3) points, started at a random point."""
    n = len(points)
    if count >= n:
        return np.arange(n)
    chosen = np.empty(count, dtype=np.int64)
    chosen[0] = rng.integers(n)
    dist = np.linalg.norm(points - points[chosen[0]], axis=1)
    for i in range(1, count):
        chosen[i] = int(np.argmax(dist))
        dist = np.minimum(dist, np.linalg.norm(points - points[chosen[i]], axis=1))
    return chosen


def sample_surface_points(mesh: trimesh.Trimesh, count: int, rng: np.random.Generator, oversample: int = 8) -> np.ndarray:
    """(count, 3) float32 evenly spread surface points: area-weighted samples thinned by FPS."""
    dense, _ = trimesh.sample.sample_surface(mesh, count * oversample, seed=int(rng.integers(2**31)))
    idx = farthest_point_sample(np.asarray(dense), count, rng)
    return np.asarray(dense[idx], dtype=np.float32)


def category_prior(category: str, num_points: int, seed: int = 0) -> np.ndarray:
    """(num_points, 3) float32 prior point set in the NOCS frame from the family's mean shape."""
    family = FAMILIES[category]
    asset = make_procedural_asset(category, family.mean_params(), f"{category}-prior")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x9A10A, sorted(FAMILIES).index(category)]))
    return sample_surface_points(asset.mesh, num_points, rng)
