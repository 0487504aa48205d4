"""The collision-shape cache key and the collision details."""

import numpy as np
import pytest
import trimesh

from simgen import collision


def test_collision_cache_key_changes_with_pybullet_and_vhacd_settings(monkeypatch):
    mesh = trimesh.creation.box((0.1, 0.2, 0.3))
    key = collision.mesh_digest(mesh)
    assert key == collision.mesh_digest(mesh, collision.pybullet_version())
    assert collision.mesh_digest(mesh, "3.2.5") != collision.mesh_digest(mesh, "3.2.6")
    assert collision.mesh_digest(mesh, detail="fine") != key
    monkeypatch.setitem(collision.VHACD_PRESETS["standard"], "resolution", 50000)
    assert collision.mesh_digest(mesh) != key


def test_an_unknown_collision_detail_is_refused():
    with pytest.raises(ValueError, match="'coarse'.*standard, fine"):
        collision.vhacd_settings("coarse")


def hull_excess_p95(asset, path) -> float:
    """p95 of how far (m, metric) sampled surface points of the hulls in ``path`` lie outside the mesh."""
    hulls = trimesh.load(path, force="mesh", process=False)
    points, _ = trimesh.sample.sample_surface(hulls, 4000, seed=0)
    outside = np.maximum(-trimesh.proximity.signed_distance(asset.mesh, points), 0.0)
    return float(np.quantile(outside, 0.95)) * asset.metric_scale


def test_fine_hulls_follow_a_concave_mesh_more_closely(tmp_path):
    """A bottle (concave at its shoulder): the fine decomposition sticks out of the mesh less."""
    from simgen.assets.library import build_asset_pool
    from simgen.recipe import AssetsConfig

    pool = build_asset_pool(AssetsConfig(instances_per_category=1), ("bottle",), seed=0)
    asset = pool.all_assets()[0]
    assert not collision.is_convex_enough(asset.mesh)
    standard = collision.collision_mesh_path(asset, tmp_path, "standard")
    fine = collision.collision_mesh_path(asset, tmp_path, "fine")
    assert standard != fine and standard.exists() and fine.exists()
    assert fine == collision.cached_collision_path(asset, tmp_path, "fine")
    assert hull_excess_p95(asset, fine) < 0.75 * hull_excess_p95(asset, standard)  # 1.3 against 2.4 mm
