"""The grasping environment: gymnasium conformance, determinism, the attempt's outcomes, robustness."""

from __future__ import annotations

import ast
import dataclasses
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pybullet
import pytest
from gymnasium.utils.env_checker import check_env

import simgen.envs
from simgen.config import ConfigError
from simgen.envs import GRASP_ENV_IDS, GraspEnv, GraspEnvConfig, load_grasp_env_config
from simgen.envs.grasp_world import OUTCOMES, AttemptConfig
from simgen.transforms import make_transform
from conftest import tiny

#: The recipes' standard hulls: the fine ones (the env's default) take 3-18 s of V-HACD per asset,
#: and these tests make every category's; ``test_the_env_simulates_fine_hulls_by_default`` covers it.
SMALL = GraspEnvConfig(max_instances=4, collision_detail="standard")
OBSERVATION_KEYS = {"depth", "instance_mask", "intrinsics", "camera_to_world", "valid", "instance_ids", "categories",
                    "points", "normals", "visible_pixels"}


def make_small(env_id: str = "simgen/TabletopGrasp-v0", cache_dir=None, **kwargs):
    recipe = tiny(GRASP_ENV_IDS[env_id])
    return gymnasium.make(env_id, recipe=recipe, config=kwargs.pop("config", SMALL), cache_dir=cache_dir, **kwargs)


def connected_clients() -> set[int]:
    return {i for i in range(64) if pybullet.getConnectionInfo(physicsClientId=i)["isConnected"]}


def top_down_action(env, obj) -> np.ndarray:
    """A top-down grasp 2 cm below the top of ``obj`` (a SceneObject), closing across its narrower side."""
    v = obj.metric_vertices_world()
    top = v[:, 2].max()
    near_top = v[v[:, 2] > top - 0.03]
    centre = (near_top.min(0) + near_top.max(0)) / 2
    extent = near_top.max(0) - near_top.min(0)
    closing = np.array([1.0, 0.0, 0.0]) if extent[0] < extent[1] else np.array([0.0, 1.0, 0.0])
    approach = np.array([0.0, 0.0, -1.0])
    R = np.stack([np.cross(closing, approach), closing, approach], axis=1)
    width = min(env.unwrapped.gripper.max_opening, float(min(extent[:2])) + 0.02)
    return env.unwrapped.action_codec.encode(make_transform(R, [centre[0], centre[1], top - 0.02]), width)


@pytest.mark.parametrize("env_id", sorted(GRASP_ENV_IDS))
def test_check_env_passes_without_warnings(env_id, cache_dir):
    env = make_small(env_id, cache_dir, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=False)
    assert [str(w.message) for w in caught] == []
    env.close()
    env.close()  # twice is safe


def test_reset_seed_reproduces_the_episode_and_seeds_differ(cache_dir):
    env = make_small(cache_dir=cache_dir, ground_truth=True)
    a, info_a = env.reset(seed=3)
    b, info_b = env.reset(seed=3)
    c, _ = env.reset(seed=4)
    assert set(a) == OBSERVATION_KEYS
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    np.testing.assert_array_equal(info_a["ground_truth"]["nocs_to_world"], info_b["ground_truth"]["nocs_to_world"])
    assert not np.array_equal(a["depth"], c["depth"])
    # the same actions replay the same outcomes
    env.reset(seed=3)
    first = [env.step(top_down_action(env, env.unwrapped._world.objects[0]))[4]["outcome"] for _ in range(2)]
    env.reset(seed=3)
    second = [env.step(top_down_action(env, env.unwrapped._world.objects[0]))[4]["outcome"] for _ in range(2)]
    assert first == second
    env.close()


def test_observation_holds_no_ground_truth_unless_asked(cache_dir):
    env = make_small(cache_dir=cache_dir)
    obs, info = env.reset(seed=0)
    assert "ground_truth" not in info
    assert set(obs) == OBSERVATION_KEYS
    n = int(obs["valid"].sum())
    assert n >= 1 and np.all(obs["valid"][:n] == 1) and np.all(obs["valid"][n:] == 0)
    assert np.all(np.diff(obs["instance_ids"][:n]) > 0)
    assert np.all(obs["points"][n:] == 0)
    # every valid cloud lies on its instance's pixels' depth: the points back-project from the mask
    K = obs["intrinsics"]
    for k in range(n):
        uv = obs["points"][k][:, :2] / obs["points"][k][:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        u, v = np.round(uv).astype(int).T
        assert np.mean(obs["instance_mask"][v, u] == obs["instance_ids"][k]) > 0.95
    env.close()


def test_ground_truth_rows_match_the_observed_slots(cache_dir):
    env = make_small(cache_dir=cache_dir, ground_truth=True)
    obs, info = env.reset(seed=1)
    truth = info["ground_truth"]
    n = int(obs["valid"].sum())
    np.testing.assert_array_equal(truth["instance_ids"], obs["instance_ids"][:n])
    # p_cam = s R p_nocs + t puts the true complete shape around the observed partial cloud
    for k in range(n):
        shape_cam = truth["scale"][k] * truth["dense_points"][k] @ truth["rotation"][k].T + truth["translation"][k]
        gap = np.linalg.norm(obs["points"][k][:, None] - shape_cam[None], axis=2).min(axis=1)
        assert np.median(gap) < 0.01
    env.close()


def test_top_down_grasp_lifts_a_narrow_object_and_removes_it(cache_dir):
    recipe = tiny("tabletop", objects__categories=("bottle",))  # necks and caps narrower than the stroke
    env = GraspEnv(recipe, SMALL, cache_dir=cache_dir)
    outcomes = []
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        target = env._world.objects[0]
        obs, reward, terminated, truncated, info = env.step(top_down_action(env, target))
        outcomes.append(info["outcome"])
        if info["outcome"] == "success":
            assert reward == 1.0 and info["grasped_instance"] == target.instance_id
            assert target.instance_id not in obs["instance_ids"]
            assert info["objects_remaining"] == info["objects_placed"] - 1 - len(info["knocked_off"])
    assert outcomes.count("success") >= 2, outcomes


def test_a_grasp_wider_than_the_stroke_collides_with_its_target(cache_dir):
    recipe = tiny("tabletop", objects__categories=("bowl",))  # rims 12-20 cm across
    env = GraspEnv(recipe, SMALL, cache_dir=cache_dir)
    env.reset(seed=0)
    target = env._world.objects[0]
    _, _, _, _, info = env.step(top_down_action(env, target))
    assert info["outcome"] in ("collision_pregrasp", "collision_approach", "empty"), info["outcome"]
    assert info["outcome"] == "empty" or info["collided_with"] == target.instance_id
    env.close()
    env.close()


def test_failures_are_named(cache_dir):
    env = make_small(cache_dir=cache_dir)
    env.reset(seed=2)
    codec = env.unwrapped.action_codec
    down = np.diag([1.0, -1.0, -1.0])  # approach straight down
    _, reward, _, _, info = env.step(codec.encode(make_transform(down, [0.55, 0.42, 0.3]), 0.08))
    assert info["outcome"] == "empty" and reward == 0.0  # closes on air at a table corner
    _, _, _, truncated, info = env.step(codec.encode(make_transform(down, [0.0, 0.0, 0.0]), 0.08))
    assert info["outcome"] in ("collision_pregrasp", "collision_approach")  # the fingertips reach into the table
    assert truncated and info["truncation"] == "consecutive_failures"
    env.close()


def test_actions_are_checked_and_clipped(cache_dir):
    env = make_small(cache_dir=cache_dir)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([0, 0, 0, 0, 0, 0, np.nan], np.float32))
    with pytest.raises(ValueError, match="7 values"):
        env.step(np.zeros(6, np.float32))
    _, _, _, _, info = env.step(np.array([5, 0, 0.5, 0, 0, 0, 1], np.float32))
    assert info["action_clipped"] and info["outcome"] in OUTCOMES
    codec = env.unwrapped.action_codec
    pose = make_transform(np.diag([1.0, -1.0, -1.0]), [0.1, -0.2, 0.3])
    decoded, width = codec.decode(codec.encode(pose, 0.05))
    np.testing.assert_allclose(decoded, pose, atol=1e-6)
    assert width == pytest.approx(0.05, abs=1e-7)
    env.close()


def test_knocked_off_object_is_removed_and_reported(cache_dir):
    env = make_small(cache_dir=cache_dir)
    obs, info = env.reset(seed=5)
    world = env.unwrapped._world
    victim = world.objects[0].instance_id
    world.client.resetBasePositionAndOrientation(world.bodies[victim], [2.0, 0.0, -0.3], [0, 0, 0, 1])
    codec = env.unwrapped.action_codec
    obs, _, _, _, info = env.step(codec.encode(make_transform(np.diag([1.0, -1.0, -1.0]), [0.55, 0.42, 0.3]), 0.08))
    assert victim in info["knocked_off"] and victim in info["removed"]
    assert victim not in obs["instance_ids"][obs["valid"] == 1]
    assert info["objects_remaining"] == info["objects_placed"] - 1
    env.close()


def test_settle_stops_when_the_poses_stop_changing(cache_dir):
    env = make_small(cache_dir=cache_dir)
    env.reset(seed=4)
    world = env.unwrapped._world
    window = world.world.config.settle_window
    assert world.settle() == window  # a settled scene is at rest at the first full window
    body = next(iter(world.bodies.values()))
    pose = world.client.getBasePositionAndOrientation(body)
    # The test reads poses only: a pose that held still is at rest ...
    assert world.world.moved_within([pose], [pose], window)
    # ... and one that moved or turned more than the thresholds allow over the window is not.
    shifted = (np.add(pose[0], [0.002, 0.0, 0.0]), pose[1])
    turned = (pose[0], pybullet.getQuaternionFromEuler([0.0, 0.0, 0.02]))
    level = (pose[0], [0.0, 0.0, 0.0, 1.0])
    assert not world.world.moved_within([pose], [shifted], window)
    assert not world.world.moved_within([level], [turned], window)
    # A pushed body settles, but only after it has slid for a while.
    world.client.resetBaseVelocity(body, [0.3, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert window < world.settle() <= world.attempt_config.max_settle_steps
    env.close()


def test_thousand_random_actions_run_clean_and_leak_no_client(cache_dir):
    before = connected_clients()
    # quick motions and a small camera: the test is about robustness, not grasp quality
    fast = dataclasses.replace(SMALL, max_consecutive_failures=3, attempt=AttemptConfig(approach_speed=0.5, lift_speed=0.6, close_steps=24,
                                                            hold_steps=8, max_settle_steps=96))
    recipe = tiny("pile", camera__width=160, camera__height=120, camera__fx=148.0, camera__fy=148.0,
                  camera__cx=80.0, camera__cy=60.0, observation__points_per_instance=64,
                  observation__min_visible_pixels=10)
    env = gymnasium.make("simgen/PileGrasp-v0", recipe=recipe, config=fast, cache_dir=cache_dir)
    env.action_space.seed(0)
    env.reset(seed=0)
    episodes, outcomes = 1, set()
    for _ in range(1000):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        outcomes.add(info["outcome"])
        assert env.observation_space.contains(obs)
        if terminated or truncated:
            env.reset()
            episodes += 1
        assert len(connected_clients() - before) <= 2  # the episode's world and the settler's, never more
    env.close()
    assert connected_clients() == before
    assert episodes > 100 and outcomes <= set(OUTCOMES)


def test_async_vector_env_steps_resets_and_closes(cache_dir):
    recipe = tiny("tabletop")
    kwargs = dict(recipe=recipe, config=SMALL, cache_dir=str(cache_dir))
    envs = gymnasium.make_vec("simgen/TabletopGrasp-v0", num_envs=2, vectorization_mode="async", **kwargs)
    obs, _ = envs.reset(seed=11)
    assert not np.array_equal(obs["depth"][0], obs["depth"][1])  # distinct sub-environment seeds
    actions = np.zeros((2, 7), np.float32)
    actions[:, 2] = 0.2
    obs2, rewards, terminated, truncated, infos = envs.step(actions)
    assert obs2["depth"].shape[0] == 2 and rewards.shape == (2,)
    envs.close()
    again = gymnasium.make_vec("simgen/TabletopGrasp-v0", num_envs=2, vectorization_mode="async", **kwargs)
    obs_again, _ = again.reset(seed=11)
    np.testing.assert_array_equal(obs_again["depth"], obs["depth"])  # reproducible from the seed
    again.close()


def test_render_and_attempt_frames(cache_dir):
    env = make_small(cache_dir=cache_dir, render_mode="rgb_array")
    env.reset(seed=0)
    image = env.render()
    h, w = env.unwrapped.recipe.camera.height, env.unwrapped.recipe.camera.width
    assert image.shape == (h, w, 3) and image.dtype == np.uint8 and image.std() > 10
    env.step(top_down_action(env, env.unwrapped._world.objects[0]))
    frames = env.unwrapped.attempt_frames
    assert 1 <= len(frames) <= 4 and all(f.shape == (h, w, 3) for f in frames)
    env.close()


def test_config_yaml_rejects_unknown_keys(tmp_path):
    good = tmp_path / "env.yaml"
    good.write_text("max_attempts: 7\nattempt:\n  lift_height: 0.1\ngripper:\n  max_opening: 0.07\n")
    config = load_grasp_env_config(good)
    assert config.max_attempts == 7 and config.attempt.lift_height == 0.1 and config.gripper.max_opening == 0.07
    bad = tmp_path / "bad.yaml"
    bad.write_text("attempt:\n  lift_hieght: 0.1\n")
    with pytest.raises(ConfigError, match="lift_hieght"):
        load_grasp_env_config(bad)
    with pytest.raises(ConfigError, match="max_instances"):
        GraspEnv(tiny("packed"), GraspEnvConfig(max_instances=2))


def test_simgen_envs_never_imports_selfsrpe():
    for path in Path(simgen.envs.__file__).parent.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not any(n.split(".")[0] == "selfsrpe" for n in names), f"{path.name} imports {names}"


def view_distance(camera_to_world: np.ndarray) -> float:
    """Metres along the camera's optical axis (OpenCV z) from its centre to the table plane z = 0:
    the distance the camera was drawn at, since it looks at a point on the table."""
    eye, forward = camera_to_world[:3, 3], camera_to_world[:3, 2]
    return float(-eye[2] / forward[2])


def test_camera_distance_comes_from_the_env_config_or_the_recipe(cache_dir):
    fixed = make_small(cache_dir=cache_dir, config=dataclasses.replace(SMALL, camera_distance=(1.05, 1.05)))
    recipe_range = make_small(cache_dir=cache_dir, config=dataclasses.replace(SMALL, camera_distance=None))
    low, high = recipe_range.unwrapped.recipe.camera.distance
    for seed in range(3):
        assert view_distance(fixed.reset(seed=seed)[0]["camera_to_world"]) == pytest.approx(1.05, abs=1e-4)
        d = view_distance(recipe_range.reset(seed=seed)[0]["camera_to_world"])
        assert low - 1e-4 <= d <= high + 1e-4
    fixed.close()
    recipe_range.close()
    assert GraspEnvConfig().camera_distance == (0.85, 1.1)
    for bad in ((0.0, 1.0), (1.2, 0.9)):
        with pytest.raises(ConfigError, match="camera_distance"):
            GraspEnvConfig(camera_distance=bad)


def test_the_close_stops_once_the_pads_stall_on_the_object():
    from pybullet_utils import bullet_client

    from simgen.envs.gripper import Gripper, GripperDynamics
    from simgen.envs.gripper_geometry import GripperGeometry

    client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
    try:
        client.setGravity(0, 0, 0)
        hand_pose = make_transform(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.5])  # pointing down
        gripper = Gripper(client, GripperGeometry(), GripperDynamics(), hand_pose)
        box_half_width = 0.02  # a 4 cm block between the pads (closing axis y)
        shape = client.createCollisionShape(pybullet.GEOM_BOX, halfExtents=[0.01, box_half_width, 0.01])
        box = client.createMultiBody(0.0, shape, basePosition=[0.0, 0.0, 0.5])  # static: it cannot slide away
        gripper.teleport(hand_pose, 0.08)
        stalled = gripper.close(240, stall_window=8, stall_tolerance=2e-4)
        assert 8 <= stalled < 240  # 2 cm a finger at 0.1 m/s is 48 steps
        assert gripper.opening() == pytest.approx(2 * box_half_width, abs=2e-3)
        assert box in gripper.bodies_between_fingers()
        client.removeBody(box)
        gripper.teleport(hand_pose, 0.08)
        assert gripper.close(240) == 240  # no stall test: every step is simulated
        assert gripper.opening() < 1e-3  # closed on nothing
    finally:
        client.disconnect()


FROZEN = dataclasses.replace(SMALL, attempt=AttemptConfig(freeze_margin=0.05))  # the default, said here


def test_freezing_keeps_the_hands_reach_dynamic_and_restores_the_rest(cache_dir):
    env = GraspEnv(tiny("pile", objects__count=(4, 4)), FROZEN, cache_dir=cache_dir)
    env.reset(seed=1)
    world = env._world
    c = world.client
    bodies = dict(world.bodies)
    dynamics = {b: c.getDynamicsInfo(b, -1) for b in bodies.values()}
    poses = {b: c.getBasePositionAndOrientation(b) for b in bodies.values()}
    # A box far above the table reaches nothing: every object is frozen and none moves.
    frozen = world.freeze_far_objects(np.array([[0.0, 0.0, 5.0], [0.1, 0.1, 5.1]]), 0.05)
    assert sorted(frozen) == sorted(bodies.items())
    assert all(c.getDynamicsInfo(b, -1)[0] == 0.0 for b in bodies.values())
    for _ in range(50):
        c.stepSimulation()
    assert all(c.getBasePositionAndOrientation(b) == poses[b] for b in bodies.values())
    world.unfreeze(frozen)
    for b, info in dynamics.items():  # mass, friction and principal inertia as before
        after = c.getDynamicsInfo(b, -1)
        assert after[0] == info[0] and after[1] == info[1]
        np.testing.assert_allclose(after[2], info[2], rtol=1e-12)
    # A box at one object's centre keeps it dynamic, and every object touching it, though the box
    # is not in their bounding boxes (the hand may lift the object from under them); the rest freeze.
    target = world.objects[0]
    centre = np.asarray(poses[bodies[target.instance_id]][0])
    frozen = world.freeze_far_objects(np.stack([centre, centre]), 0.0)
    frozen_bodies = {b for _, b in frozen}
    touching = {p[2] for p in c.getContactPoints(bodyA=bodies[target.instance_id])} & set(bodies.values())
    beside = [b for b in touching if not np.all((np.asarray(c.getAABB(b)[0]) <= centre) & (centre <= c.getAABB(b)[1]))]
    assert beside, "the scene should have an object touching the target away from its centre"
    assert bodies[target.instance_id] not in frozen_bodies and not touching & frozen_bodies
    assert frozen_bodies, "the scene should have objects away from the target"
    dynamic = set(bodies.values()) - frozen_bodies
    assert all((c.getDynamicsInfo(b, -1)[0] > 0) == (b in dynamic) for b in bodies.values())
    c.resetBaseVelocity(bodies[target.instance_id], [0.0, 0.0, 0.5], [0.0, 0.0, 0.0])
    c.stepSimulation()
    assert c.getBasePositionAndOrientation(bodies[target.instance_id])[0] != poses[bodies[target.instance_id]][0]
    world.unfreeze(frozen)
    # The swept box holds the hand at the pre-grasp, the grasp and the lifted pose.
    grasp = make_transform(np.diag([1.0, -1.0, -1.0]), [0.05, -0.02, 0.04])
    world.gripper.teleport(grasp @ make_transform(translation=[0.0, 0.0, -0.05]), 0.08)
    swept = world.swept_box(grasp)
    for z in (0.04 + 0.05, 0.04, 0.04 + world.attempt_config.lift_height):  # the TCP's heights on the way
        assert swept[0][2] <= z <= swept[1][2]
    assert swept[1][2] - swept[0][2] > world.attempt_config.lift_height + 0.05
    env.close()


def test_an_attempt_with_freezing_reports_it_and_leaves_every_object_dynamic(cache_dir):
    recipe = tiny("tabletop", objects__categories=("bottle",), objects__count=(4, 4))
    env = GraspEnv(recipe, FROZEN, cache_dir=cache_dir)
    outcomes, frozen = [], []
    for seed in range(3):
        env.reset(seed=seed)
        target = env._world.objects[0]
        _, _, _, _, info = env.step(top_down_action(env, target))
        outcomes.append(info["outcome"])
        frozen.append(info["frozen_objects"])
        c = env._world.client
        assert all(c.getDynamicsInfo(b, -1)[0] > 0 for b in env._world.bodies.values())
    assert outcomes.count("success") >= 2, outcomes
    assert 0 < max(frozen) < 4
    env.close()
    unfrozen = GraspEnv(recipe, dataclasses.replace(SMALL, attempt=AttemptConfig(freeze_margin=None)),
                        cache_dir=cache_dir)
    unfrozen.reset(seed=int(np.argmax(frozen)))
    _, _, _, _, info = unfrozen.step(top_down_action(unfrozen, unfrozen._world.objects[0]))
    assert info["frozen_objects"] == 0
    unfrozen.close()


def test_attempt_config_rejects_a_negative_freeze_margin():
    for bad in (-0.01, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="freeze_margin"):
            AttemptConfig(freeze_margin=bad)


def test_attempt_config_rejects_a_negative_stall_window():
    with pytest.raises(ConfigError, match="close_stall_window"):
        AttemptConfig(close_stall_window=-1)


def test_only_contact_points_within_the_touch_distance_are_touches():
    """PyBullet also reports points a few millimetres apart; those are near misses, not touches."""
    from pybullet_utils import bullet_client

    from simgen.envs.gripper import Gripper, GripperDynamics
    from simgen.envs.gripper_geometry import GripperGeometry

    client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
    try:
        gripper = Gripper(client, GripperGeometry(), GripperDynamics(),
                          make_transform(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.5]))

        class Reported:  # the real client, with the contact points PyBullet would report
            def __init__(self, points):
                self.points = points

            def __getattr__(self, name):
                return getattr(client, name)

            def getContactPoints(self, bodyA, linkIndexA=None):  # noqa: N802, N803 (PyBullet's names)
                return [p for p in self.points if linkIndexA is None or p[3] == linkIndexA]

        def point(body, link, distance):
            return (0, gripper.body, body, link, -1, (0, 0, 0), (0, 0, 0), (0, 0, 1), distance, 0.0)

        left, right = Gripper.LEFT, Gripper.RIGHT
        gripper.client = Reported([point(7, -1, 0.003)])
        assert gripper.touching() is None  # the palm 3 mm from body 7: a near miss
        gripper.client = Reported([point(7, -1, 0.003), point(8, left, 0.002), point(8, right, 0.0)])
        assert gripper.touching() == 8  # the right pad touches body 8
        assert gripper.bodies_between_fingers() == set()  # the left one is 2 mm from it
        gripper.client = Reported([point(7, -1, 0.003), point(9, -1, -1e-4), point(8, left, -2e-4),
                                   point(8, right, 4e-4)])
        assert gripper.touching() == 9
        assert gripper.touching(frozenset({9})) == 8
        assert gripper.bodies_between_fingers() == {8}
    finally:
        client.disconnect()


def test_gripper_dynamics_rejects_a_negative_touch_distance():
    from simgen.envs.gripper import GripperDynamics

    with pytest.raises(ConfigError, match="touch_distance"):
        GripperDynamics(touch_distance=-1e-3)


def test_the_env_simulates_fine_hulls_by_default(cache_dir):
    from simgen.collision import cached_collision_path

    recipe = tiny("tabletop", objects__categories=("bottle",))
    assert recipe.physics.collision_detail == "standard"
    env = GraspEnv(recipe, GraspEnvConfig(max_instances=4), cache_dir=cache_dir)
    assert GraspEnvConfig().collision_detail == "fine" and env.recipe.physics.collision_detail == "fine"
    env.reset(seed=0)
    world = env._world
    assert world.world.config.collision_detail == "fine"
    assert all(cached_collision_path(o.asset, cache_dir, "fine").exists() for o in world.objects)
    env.close()
    kept = GraspEnv(recipe, GraspEnvConfig(max_instances=4, collision_detail=None), cache_dir=cache_dir)
    assert kept.recipe.physics.collision_detail == "standard"
    kept.close()
    with pytest.raises(ConfigError, match="collision_detail: unknown detail 'coarse'"):
        GraspEnvConfig(collision_detail="coarse")


def test_a_recipe_with_an_unknown_collision_detail_is_refused(tmp_path):
    from simgen.recipe import load_recipe

    path = tmp_path / "bad.yaml"
    path.write_text((Path(simgen.envs.grasp_env.SCENES_DIR) / "tabletop.yaml").read_text()
                    + "\nphysics:\n  collision_detail: coarse\n")
    with pytest.raises(ConfigError, match="physics.collision_detail: unknown detail 'coarse'"):
        load_recipe(path)


def test_the_env_settles_new_scenes_with_the_pose_rest_test(tmp_path):
    from simgen.recipe import load_recipe

    recipe = tiny("pile", objects__categories=("bottle",))
    assert recipe.physics.rest_test == "velocity"  # the datasets' generator is unchanged
    env = GraspEnv(recipe, GraspEnvConfig(max_instances=4, collision_detail=None))
    assert GraspEnvConfig().rest_test == "pose" and env.recipe.physics.rest_test == "pose"
    assert env._generator.physics.config.rest_test == "pose"
    env.close()
    kept = GraspEnv(recipe, GraspEnvConfig(max_instances=4, collision_detail=None, rest_test=None))
    assert kept.recipe.physics.rest_test == "velocity"
    kept.close()
    with pytest.raises(ConfigError, match="rest_test: unknown test 'speed'"):
        GraspEnvConfig(rest_test="speed")
    path = tmp_path / "bad.yaml"
    path.write_text((Path(simgen.envs.grasp_env.SCENES_DIR) / "tabletop.yaml").read_text()
                    + "\nphysics:\n  rest_test: speed\n")
    with pytest.raises(ConfigError, match="physics.rest_test: unknown test 'speed'"):
        load_recipe(path)
