"""The share of a grasp's finger sweep through space the depth camera did not see."""

from __future__ import annotations

import numpy as np
import pytest
from envs_fixtures import FakeGraspEnv

from selfsrpe.envs import BestGraspPolicy, EstimatorWrapper
from selfsrpe.envs.action_adapter import GraspFeasibility
from selfsrpe.envs.policy import topdown_rotation
from selfsrpe.envs.unseen_space import gripper_samples, unseen_fractions
from simgen.config import ConfigError
from simgen.envs.gripper_geometry import FRANKA_LIKE
from simgen.transforms import apply, make_transform

K = np.array([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])
H, W = 240, 320
#: A camera 1 m above the world origin looking straight down (OpenCV: z forward = world -z).
CAMERA_DOWN = make_transform(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 1.0])


def topdown(x: float, y: float, z: float, closing=(0.0, 1.0)) -> np.ndarray:
    return make_transform(topdown_rotation(np.asarray(closing, float)), [x, y, z])


def test_fingers_in_front_of_the_surface_are_seen_and_behind_it_unseen():
    table = np.full((H, W), 1.0, np.float32)  # the table plane, world z = 0
    above = topdown(0.0, 0.0, 0.2)
    assert unseen_fractions(above[None], [0.05], table, K, CAMERA_DOWN)[0] == 0.0
    # a lid 10 cm above the table over the whole view: fingers sweeping down to 5 cm are hidden
    lid = np.full((H, W), 0.9, np.float32)
    hidden = unseen_fractions(topdown(0.0, 0.0, 0.05)[None], [0.05], lid, K, CAMERA_DOWN,
                              pregrasp_distance=0.0, approach_checks=2)[0]
    assert hidden == 1.0
    # within the depth margin of the surface: still seen
    assert unseen_fractions(topdown(0.0, 0.0, 0.105)[None], [0.05], lid, K, CAMERA_DOWN, pregrasp_distance=0.0,
                            approach_checks=2, depth_margin=0.05)[0] == 0.0


def test_one_finger_behind_an_object_is_half_the_fingers():
    """A 10 cm slab over world x < 0 hides the space under it: a grasp whose -x finger comes down
    under the slab and whose +x finger comes down beside it on the open table."""
    depth = np.full((H, W), 1.0, np.float32)
    depth[:, :W // 2] = 0.9  # world x < 0 is a slab 10 cm tall
    width = 0.04
    # closing axis along world x: the -x finger at x = -(w/2 + t/2) = -2.5 cm, under the slab
    grasp = topdown(0.0, 0.0, 0.02, closing=(1.0, 0.0))
    fraction = unseen_fractions(grasp[None], [width], depth, K, CAMERA_DOWN, pregrasp_distance=0.0,
                                approach_checks=2)[0]
    assert fraction == pytest.approx(0.5)
    # closing across the slab's edge direction (world y): both fingers straddle x = 0, half in each
    across = topdown(0.03, 0.0, 0.02, closing=(0.0, 1.0))
    assert unseen_fractions(across[None], [width], depth, K, CAMERA_DOWN, pregrasp_distance=0.0,
                            approach_checks=2)[0] == 0.0


def test_the_deepest_pose_decides_and_outside_the_image_is_unseen():
    lid = np.full((H, W), 0.9, np.float32)  # hides everything below world z = 0.1
    # the sweep starts 20 cm up (seen) and ends with the fingertips 2 cm below the lid's surface
    grasp = topdown(0.0, 0.0, 0.09)
    swept = unseen_fractions(grasp[None], [0.05], lid, K, CAMERA_DOWN, pregrasp_distance=0.2, approach_checks=5,
                             depth_margin=0.0)[0]
    final_only = unseen_fractions(grasp[None], [0.05], lid, K, CAMERA_DOWN, pregrasp_distance=0.0,
                                  approach_checks=2, depth_margin=0.0)[0]
    assert 0.0 < swept == final_only < 1.0
    far_off = topdown(5.0, 0.0, 0.2)  # projects outside the 320 x 240 image
    assert unseen_fractions(far_off[None], [0.05], lid, K, CAMERA_DOWN)[0] == 1.0


def test_pixels_without_a_return_are_not_counted():
    no_return = np.zeros((H, W), np.float32)
    assert unseen_fractions(topdown(0.0, 0.0, 0.05)[None], [0.05], no_return, K, CAMERA_DOWN)[0] == 0.0


def test_unseen_fractions_follow_the_opening_and_check_their_input():
    points, side = gripper_samples(FRANKA_LIKE)
    assert points.shape == (72, 3) and set(np.unique(side)) == {-1.0, 1.0}
    depth = np.full((H, W), 1.0, np.float32)
    depth[:, :W // 2 - 20] = 0.9  # the 10 cm slab ends 6.7 cm left of the origin (20 px at 1 m / 300 px)
    grasp = topdown(0.0, 0.0, 0.02, closing=(1.0, 0.0))
    narrow, wide = unseen_fractions(np.stack([grasp, grasp]), [0.04, 0.16], depth, K, CAMERA_DOWN,
                                    pregrasp_distance=0.0, approach_checks=2)
    assert narrow == 0.0 and wide == pytest.approx(0.5)
    with pytest.raises(ValueError, match="2 poses but 1 widths"):
        unseen_fractions(np.stack([grasp, grasp]), [0.04], depth, K, CAMERA_DOWN)
    assert unseen_fractions(np.zeros((0, 4, 4)), [], depth, K, CAMERA_DOWN).shape == (0,)


def test_grasp_feasibility_rejects_bad_unseen_settings():
    with pytest.raises(ConfigError, match="unseen_weight"):
        GraspFeasibility(unseen_weight=-1.0)
    with pytest.raises(ConfigError, match="max_unseen_fraction"):
        GraspFeasibility(max_unseen_fraction=1.5)
    with pytest.raises(ConfigError, match="unseen_depth_margin"):
        GraspFeasibility(unseen_depth_margin=-0.01)


def test_the_policy_ranks_and_drops_grasps_by_their_unseen_fraction():
    """With the unseen fractions set by hand: 1 on the default choice's instance, 0 elsewhere, the
    limit and a large weight both move the choice to another instance; 1 everywhere, the limit
    leaves no grasp and the weight keeps the order, each score lowered by the weight."""
    env = EstimatorWrapper(FakeGraspEnv(ground_truth=True), "oracle", shape_points=256)
    obs, _ = env.reset(seed=0)
    default = BestGraspPolicy.from_env(env)(obs)
    assert default.fallback is None
    slots = np.flatnonzero(obs["valid"])
    camera_to_world = obs["camera_to_world"].astype(np.float64)
    centres = {int(s): apply(camera_to_world, obs["estimate"]["translation"][s][None].astype(np.float64))[0]
               for s in slots}

    def on_default_instance(pose):  # the TCP is nearest the default choice's instance
        return 1.0 if min(centres, key=lambda s: np.linalg.norm(pose[:3, 3] - centres[s])) == default.slot else 0.0

    def policy_with(fraction_of_pose, **settings):
        policy = BestGraspPolicy.from_env(env, feasibility=GraspFeasibility(**settings))
        policy.adapter.unseen_fractions = lambda o, poses, widths: np.array([fraction_of_pose(p) for p in poses])
        return policy

    for settings in ({"max_unseen_fraction": 0.5}, {"unseen_weight": 10.0}):
        moved = policy_with(on_default_instance, **settings)(obs)
        assert moved.fallback is None and moved.instance_id != default.instance_id, settings
    assert policy_with(lambda pose: 1.0, max_unseen_fraction=0.5)(obs).fallback == "centroid_topdown"
    weighted = policy_with(lambda pose: 1.0, unseen_weight=0.3)(obs)
    np.testing.assert_allclose(weighted.grasp_to_world, default.grasp_to_world)
    assert weighted.score == pytest.approx(default.score - 0.3)
