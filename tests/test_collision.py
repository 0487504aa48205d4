"""The collision-shape cache key."""

import trimesh

from simgen import collision


def test_collision_cache_key_changes_with_pybullet_and_vhacd_settings(monkeypatch):
    mesh = trimesh.creation.box((0.1, 0.2, 0.3))
    key = collision.mesh_digest(mesh)
    assert key == collision.mesh_digest(mesh, collision.pybullet_version())
    assert collision.mesh_digest(mesh, "3.2.5") != collision.mesh_digest(mesh, "3.2.6")
    monkeypatch.setitem(collision.VHACD_SETTINGS, "resolution", 50000)
    assert collision.mesh_digest(mesh) != key
