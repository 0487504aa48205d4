"""Physics adapter: mesh-frame poses, settling, and the rejection checks."""

import numpy as np
import pytest

from simgen.assets.families import sample_procedural_asset
import dataclasses

from simgen.physics import REJECT_NOT_SETTLED, REJECT_OFF_TABLE, PhysicsWorld
from simgen.placement import NOCS_UP_TO_WORLD_UP
from simgen.recipe import PhysicsConfig, TableConfig
from simgen.scene import SceneObject
from simgen.transforms import make_transform


@pytest.fixture(scope="module")
def world(cache_dir):
    w = PhysicsWorld(TableConfig(), PhysicsConfig(), cache_dir)
    yield w
    w.close()


@pytest.fixture(scope="module")
def mug():
    return sample_procedural_asset("mug", np.random.default_rng(4), "mug-test")


def test_pose_is_read_in_mesh_frame_not_centre_of_mass(world, mug):
    # A mug's centre of mass is far from its bounding-box centre (handle, hollow body):
    # reading PyBullet's base pose directly would be off by that offset.
    pose = make_transform(NOCS_UP_TO_WORLD_UP, [0.1, -0.05, 0.3])
    body = world.add_body(mug, pose)
    try:
        assert np.allclose(world.mesh_pose(body, mug), pose, atol=1e-9)
        com_offset = np.linalg.norm(world._inertial(mug).inertial_in_mesh[:3, 3])
        assert com_offset > 1e-3, "test needs an asset whose centre of mass is off its mesh origin"
    finally:
        world.client.removeBody(body)


def test_upright_drop_rests_on_table(world, mug):
    lowest = (np.asarray(mug.mesh.vertices) * mug.metric_scale @ NOCS_UP_TO_WORLD_UP.T)[:, 2].min()
    obj = SceneObject(1, mug, make_transform(NOCS_UP_TO_WORLD_UP, [0, 0, -lowest + 0.02]))
    result = world.settle([obj])
    assert result.rejection is None
    settled = SceneObject(1, mug, result.poses[0])
    v = settled.metric_vertices_world()
    assert -0.001 < v[:, 2].min() < 0.004, "must rest on the table top z = 0"
    up = result.poses[0][:3, :3] @ np.array([0, 1.0, 0])
    assert np.degrees(np.arccos(np.clip(up[2], -1, 1))) < 5, "an upright mug stays upright"


def test_interpenetration_is_measured(world, mug):
    lowest = (np.asarray(mug.mesh.vertices) * mug.metric_scale @ NOCS_UP_TO_WORLD_UP.T)[:, 2].min()
    a = world.add_body(mug, make_transform(NOCS_UP_TO_WORLD_UP, [0, 0, -lowest + 0.05]))
    b = world.add_body(mug, make_transform(NOCS_UP_TO_WORLD_UP, [0.01, 0, -lowest + 0.05]))
    try:
        assert world._max_penetration([a, b]) > 0.005
    finally:
        world.client.removeBody(a)
        world.client.removeBody(b)


def test_object_off_the_table_is_rejected(world, mug):
    x = TableConfig().size_x / 2 + 0.2
    obj = SceneObject(1, mug, make_transform(NOCS_UP_TO_WORLD_UP, [x, 0, 0.1]))
    assert world.settle([obj]).rejection == REJECT_OFF_TABLE


def _upright_mug(mug, height=0.02):
    lowest = (np.asarray(mug.mesh.vertices) * mug.metric_scale @ NOCS_UP_TO_WORLD_UP.T)[:, 2].min()
    return SceneObject(1, mug, make_transform(NOCS_UP_TO_WORLD_UP, [0, 0, -lowest + height]))


def test_pose_rest_test_ignores_reported_velocities(cache_dir, mug, monkeypatch):
    # In piles PyBullet keeps reporting speeds for bodies whose poses no longer change. Stand in
    # for that by a velocity test that never passes: the velocity settle then runs to the step
    # cap and rejects, while the pose settle sees the mug stop and accepts it, resting upright.
    monkeypatch.setattr(PhysicsWorld, "all_at_rest", lambda self, bodies: False)
    results = {}
    for test in ("velocity", "pose"):
        config = dataclasses.replace(PhysicsConfig(), rest_test=test, max_steps=600)
        with PhysicsWorld(TableConfig(), config, cache_dir) as w:
            results[test] = w.settle([_upright_mug(mug)])
    assert results["velocity"].rejection == REJECT_NOT_SETTLED and results["velocity"].steps == 600
    assert results["pose"].rejection is None and results["pose"].steps < 600
    v = SceneObject(1, mug, results["pose"].poses[0]).metric_vertices_world()
    assert -0.001 < v[:, 2].min() < 0.004


def test_both_rest_tests_find_the_same_resting_pose(cache_dir, mug):
    poses, steps = {}, {}
    for test in ("velocity", "pose"):
        with PhysicsWorld(TableConfig(), dataclasses.replace(PhysicsConfig(), rest_test=test), cache_dir) as w:
            result = w.settle([_upright_mug(mug)])
        assert result.rejection is None
        poses[test], steps[test] = result.poses[0], result.steps
    assert np.abs(poses["pose"][:3, 3] - poses["velocity"][:3, 3]).max() < 1e-3
    # a pose that held still for a window passes the pose test; the mug keeps no speed to lose
    assert steps["pose"] <= steps["velocity"] + PhysicsConfig().settle_window


def test_unknown_rest_test_is_refused(world):
    with pytest.raises(ValueError, match="rest_test"):
        world.step_until_at_rest([], 8, rest_test="speed")
