"""Grasps that would still hold if the estimate were half a turn off (``selfsrpe.envs.flip_robustness``)."""

from __future__ import annotations

import numpy as np
import pytest
from envs_fixtures import FakeGraspEnv, box

from selfsrpe.envs import BestGraspPolicy, EstimatorWrapper
from selfsrpe.envs.action_adapter import GraspFeasibility
from selfsrpe.envs.flip_robustness import flip_failures, half_turns, holds_on, tied_half_turns
from selfsrpe.envs.grasp_sets import GraspSet
from simgen.config import ConfigError
from simgen.envs.gripper_geometry import FRANKA_LIKE
from simgen.transforms import make_transform


def knobbed_body(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(shape, a view of the body, a view of the knob), object frame, metres: a 10 x 6 x 6 cm body
    centred at the origin, a 2 x 3 x 2 cm knob standing on its top (+y) and a 10 x 3 x 6 cm foot
    under it, so the box centre is the body's. The views are other samples of visible faces, with
    2 mm of noise: the body's front (+z) face; the knob's front and top."""
    body = box([0.10, 0.06, 0.06], 3000, rng)
    knob = box([0.02, 0.03, 0.02], 300, rng) + [0.0, 0.045, 0.0]
    foot = box([0.10, 0.03, 0.06], 1500, rng) + [0.0, -0.045, 0.0]
    shape = np.concatenate([body, knob[knob[:, 1] > 0.031], foot[foot[:, 1] < -0.031]])

    def face(low, high, n):
        return rng.uniform(low, high, (n, 3)) + rng.normal(0.0, 0.002, (n, 3))

    body_view = face([-0.05, -0.03, 0.03], [0.05, 0.03, 0.03], 300)
    knob_view = np.concatenate([face([-0.01, 0.03, 0.01], [0.01, 0.06, 0.01], 60),
                                face([-0.01, 0.06, -0.01], [0.01, 0.06, 0.01], 40)])
    return shape, body_view, knob_view


def knob_pinch() -> GraspSet:
    """One top-down grasp (approach -y) closing along x across the knob, its tips 2 cm below the
    knob's top (y = 0.06), 6 cm open: on the shape it holds the knob; with the foot turned on top,
    its fingers stand inside the 10 cm wide foot."""
    rotation = np.stack([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], axis=1)  # columns x, y, z
    tcp = [0.0, 0.06 - 0.02 + FRANKA_LIKE.tip_beyond_tcp, 0.0]
    return GraspSet(poses=make_transform(rotation, tcp)[None], widths=np.array([0.06]), quality=np.ones(1),
                    contact_width=np.array([0.02]), support=np.array([10]), antipodal=np.ones(1))


def test_half_turns_keep_the_box_centre_and_skip_the_symmetry_axis():
    rng = np.random.default_rng(0)
    shape, _, _ = knobbed_body(rng)
    turns = half_turns(shape, "camera")
    assert sorted(turns) == ["x", "y", "z"]
    assert sorted(half_turns(shape, "bottle")) == ["x", "z"]  # about y a bottle is itself
    centre = (shape.max(0) + shape.min(0)) / 2
    for axis, turned in turns.items():
        np.testing.assert_allclose((turned.max(0) + turned.min(0)) / 2, centre, atol=1e-12)
        np.testing.assert_allclose(half_turns(turned, "camera")[axis], shape, atol=1e-12)  # twice: the shape
    # the knob's top (the shape's highest point) ends up at the bottom
    assert np.argmin(turns["x"][:, 1]) == np.argmax(shape[:, 1])


def test_a_view_of_the_body_alone_ties_the_turns_and_one_of_the_knob_breaks_them():
    rng = np.random.default_rng(1)
    shape, front, knob = knobbed_body(rng)
    assert sorted(tied_half_turns(shape, front, "camera", tolerance=0.1)) == ["x", "y", "z"]
    seen_knob = np.concatenate([front, knob])
    assert sorted(tied_half_turns(shape, seen_knob, "camera", tolerance=0.1)) == ["y"]  # y keeps the knob on top
    assert tied_half_turns(shape, np.zeros((0, 3)), "camera", tolerance=0.1) == {}


def test_the_knob_pinch_holds_on_the_shape_and_fails_under_the_turns_that_bury_the_knob():
    rng = np.random.default_rng(2)
    shape, front, knob = knobbed_body(rng)
    grasp = knob_pinch()
    assert holds_on(shape, grasp, FRANKA_LIKE, min_points=4).tolist() == [True]
    turns = half_turns(shape, "camera")
    assert holds_on(turns["x"], grasp, FRANKA_LIKE, min_points=4).tolist() == [False]
    assert holds_on(turns["y"], grasp, FRANKA_LIKE, min_points=4).tolist() == [True]
    # body alone seen: x and z tie and fail, y ties and holds -> 2 of 3
    assert flip_failures(shape, front, "camera", grasp, FRANKA_LIKE, 0.1, 4) == pytest.approx([2 / 3])
    assert flip_failures(shape, front, "bottle", grasp, FRANKA_LIKE, 0.1, 4) == pytest.approx([1.0])
    # the knob seen: only y ties, and the pinch holds under it
    assert flip_failures(shape, np.concatenate([front, knob]), "camera", grasp, FRANKA_LIKE, 0.1, 4) == [0.0]
    assert flip_failures(shape, front, "camera", GraspSet.empty(), FRANKA_LIKE, 0.1, 4).shape == (0,)


def test_flip_settings_are_checked():
    with pytest.raises(ConfigError, match="flip_weight"):
        GraspFeasibility(flip_weight=-0.5)
    with pytest.raises(ConfigError, match="flip_tie_tolerance"):
        GraspFeasibility(flip_tie_tolerance=-0.1)


def test_the_policy_takes_the_weighted_failure_share_off_the_score():
    """With the failure shares set by hand: 1 everywhere lowers every score by the weight and keeps
    the choice; the weight 0 (the default) never computes them."""
    env = EstimatorWrapper(FakeGraspEnv(ground_truth=True), "oracle", shape_points=256)
    obs, _ = env.reset(seed=0)
    default = BestGraspPolicy.from_env(env)
    default.adapter.flip_failures = lambda o, slot, grasps: pytest.fail("computed with flip_weight 0")
    chosen = default(obs)
    weighted = BestGraspPolicy.from_env(env, feasibility=GraspFeasibility(flip_weight=0.4))
    weighted.adapter.flip_failures = lambda o, slot, grasps: np.ones(len(grasps))
    moved = weighted(obs)
    np.testing.assert_allclose(moved.grasp_to_world, chosen.grasp_to_world)
    assert moved.score == pytest.approx(chosen.score - 0.4)
    # the real shares on the fake env's estimates are shares
    real = BestGraspPolicy.from_env(env, feasibility=GraspFeasibility(flip_weight=1.0)).adapter
    slot = int(np.flatnonzero(obs["valid"])[0])
    shares = real.flip_failures(obs, slot, real.grasp_set(obs, slot))
    assert shares.shape == (len(real.grasp_set(obs, slot)),) and np.all((shares >= 0) & (shares <= 1))
