"""Where test-time refinement starts: distinct rotations and yaw turns (``refinement_starts``)."""

from __future__ import annotations

import pytest
import torch

import numpy as np

from selfsrpe.geometry.transforms import rotation_about_y
from selfsrpe.model.pose_refinement import RefinementConfig, refinement_starts
from simgen.config import ConfigError


def yaw_turns(n: int) -> torch.Tensor:
    """The (n, 3, 3) turns that refinement_starts tries, 360/n degrees apart about y."""
    return torch.as_tensor(rotation_about_y(np.arange(n) * (2 * np.pi / n)), dtype=torch.float32)


def _pairs(g: int):
    """score_pairs' "all" pairing: pair p = pose p // g, scale p % g."""
    return torch.arange(g).repeat_interleave(g), torch.arange(g).repeat(g)


def _hypotheses(k: int, g: int):
    rot = torch.linalg.qr(torch.randn(k, g, 3, 3, generator=torch.Generator().manual_seed(0)))[0]
    rot = rot * torch.det(rot)[..., None, None].sign()
    return rot, torch.randn(k, g, 3, generator=torch.Generator().manual_seed(1)), torch.rand(k, g) + 0.5


def test_top_pairs_may_repeat_a_rotation_but_distinct_poses_do_not():
    k, g = 2, 5
    pose_idx, scale_idx = _pairs(g)
    R, t, s = _hypotheses(k, g)
    dist = torch.full((k, g * g), 10.0)
    dist[:, 2 * g:3 * g] = torch.arange(g, dtype=torch.float32)  # pose 2 holds the 5 best pairs
    dist[:, 4 * g + 3] = 7.0  # pose 4's best pair (scale 3)
    dist[:, 0 * g + 1] = 8.0  # pose 0's best pair (scale 1)
    dist[:, 1 * g + 4] = 9.0  # pose 1's best pair (scale 4)
    plain = refinement_starts(dist, pose_idx, scale_idx, R, t, s, RefinementConfig(steps=1, top_k=3), None)
    assert all(torch.equal(plain[0][i, j], R[i, 2]) for i in range(k) for j in range(3))
    R0, t0, s0 = refinement_starts(dist, pose_idx, scale_idx, R, t, s,
                                   RefinementConfig(steps=1, top_k=3, distinct_poses=True), None)
    for i in range(k):
        for j, (pose, scale) in enumerate([(2, 0), (4, 3), (0, 1)]):
            assert torch.equal(R0[i, j], R[i, pose]) and torch.equal(t0[i, j], t[i, pose])
            assert s0[i, j] == s[i, scale]


def test_yaw_candidates_turn_each_start_about_its_own_y_axis_and_keep_the_best_scored():
    k, g, n = 1, 3, 6
    pose_idx, scale_idx = _pairs(g)
    R, t, s = _hypotheses(k, g)
    dist = torch.arange(g * g, dtype=torch.float32)[None]
    seen = {}

    def score(Rc, tc, sc):
        seen["shape"] = Rc.shape
        # prefer the third turn (120 degrees) of the second start
        target = R[0, 1] @ yaw_turns(n)[2]
        return ((Rc - target) ** 2).sum((-1, -2))

    config = RefinementConfig(steps=1, top_k=2, distinct_poses=True, yaw_candidates=n)
    R0, t0, s0 = refinement_starts(dist, pose_idx, scale_idx, R, t, s, config, score)
    assert seen["shape"] == (k, 2 * n, 3, 3)
    assert torch.allclose(R0[0, 0], R[0, 1] @ yaw_turns(n)[2])
    assert torch.equal(t0[0, 0], t[0, 1])  # the turn is about the object's centre
    # each turn keeps the y axis (R e_y) of its start
    assert torch.allclose((R[0, 1] @ yaw_turns(n))[:, :, 1], R[0, 1, :, 1].expand(n, 3), atol=1e-6)


def test_the_yaw_candidates_config_is_checked():
    with pytest.raises(ConfigError, match="yaw_candidates"):
        RefinementConfig(yaw_candidates=-1)


def _asymmetric_shape() -> torch.Tensor:
    """(M, 3) NOCS points: a box's surface with a bump on its top, so upside down it fits worse."""
    rng = np.random.default_rng(0)
    box = rng.uniform(-1, 1, (400, 3)) * [0.2, 0.3, 0.15]
    face = rng.integers(0, 3, 400)
    box[np.arange(400), face] = np.sign(rng.uniform(-1, 1, 400)) * np.array([0.2, 0.3, 0.15])[face]
    bump = rng.normal(size=(100, 3)) * 0.04 + [0.1, 0.34, 0.0]
    return torch.as_tensor(np.concatenate([box, bump]), dtype=torch.float32)


def test_half_turn_restarts_find_the_pose_that_a_flipped_start_cannot_refine_to():
    from selfsrpe.geometry.transforms import HALF_TURNS, axis_angle_to_matrix
    from selfsrpe.model.hypotheses import pose_shapes
    from selfsrpe.model.pose_refinement import half_turn_restart, refine_poses
    from selfsrpe.model.pose_score import ScoreConfig, visible_mask

    shape = _asymmetric_shape()[None]  # (1, M, 3)
    R_true = torch.as_tensor(axis_angle_to_matrix(np.array([1.0, 0.3, 0.2]), 0.5), dtype=torch.float32)[None]
    t_true, s_true = torch.tensor([[0.02, -0.01, 0.8]]), torch.tensor([0.3])
    posed = pose_shapes(shape, R_true[:, None], t_true[:, None], s_true[:, None])  # (1, 1, M, 3)
    seen = posed[0, 0][visible_mask(posed, s_true[:, None])[0, 0]][None]
    mask = torch.ones(seen.shape[:2], dtype=torch.bool)
    score = ScoreConfig(kind="visible")
    config = RefinementConfig(steps=30, learning_rate=0.02, half_turn_restarts=True)
    upside_down = R_true @ torch.as_tensor(HALF_TURNS[1], dtype=torch.float32)  # half a turn about its own x
    R, t, s, d = refine_poses(shape, upside_down[:, None], t_true[:, None], s_true[:, None], seen, mask, score, None,
                              config)
    R2, t2, s2, d2 = half_turn_restart(shape, R, t, s, seen, mask, score, None, config)

    def error_deg(A):
        cosine = (float(torch.trace(A[0] @ R_true[0].T)) - 1) / 2
        return float(np.degrees(np.arccos(np.clip(cosine, -1, 1))))

    assert error_deg(R) > 120  # the refinement alone stays near the flip
    assert error_deg(R2) < 5 and float(d2) < float(d)  # the half turn about x leads back to the truth
    assert torch.allclose(t2, t_true, atol=0.01)


def test_a_half_turn_restart_keeps_a_pose_that_is_already_best():
    from selfsrpe.model.hypotheses import pose_shapes
    from selfsrpe.model.pose_refinement import half_turn_restart
    from selfsrpe.model.pose_score import ScoreConfig, visible_mask

    shape = _asymmetric_shape()[None]
    R_true = torch.eye(3)[None]
    t_true, s_true = torch.tensor([[0.0, 0.0, 0.7]]), torch.tensor([0.3])
    posed = pose_shapes(shape, R_true[:, None], t_true[:, None], s_true[:, None])
    seen = posed[0, 0][visible_mask(posed, s_true[:, None])[0, 0]][None]
    mask = torch.ones(seen.shape[:2], dtype=torch.bool)
    R, t, s, _ = half_turn_restart(shape, R_true, t_true, s_true, seen, mask, ScoreConfig(kind="visible"), None,
                                   RefinementConfig(steps=10, learning_rate=0.02, half_turn_restarts=True))
    assert torch.allclose(R, R_true, atol=0.02) and torch.allclose(t, t_true, atol=0.005)


@pytest.mark.parametrize("enabled", [False, True])
def test_the_network_restarts_from_half_turns_only_when_configured(monkeypatch, enabled):
    import dataclasses

    import selfsrpe.model.network as network_module
    from model_fixtures import TINY, random_batch
    from selfsrpe.model.pose_score import ScoreConfig

    calls = []
    real = network_module.half_turn_restart

    def spy(shapes, rotation, *args):
        calls.append(rotation.shape)
        return real(shapes, rotation, *args)

    monkeypatch.setattr(network_module, "half_turn_restart", spy)
    config = dataclasses.replace(TINY, score=ScoreConfig(kind="visible"),
                                 refinement=RefinementConfig(steps=2, top_k=2, half_turn_restarts=enabled))
    torch.manual_seed(0)
    model = network_module.SelfSRPE(config).eval()
    batch = random_batch(dtype=torch.float32)
    with torch.no_grad():
        estimate = model.estimate(batch, "fast", generator=torch.Generator().manual_seed(1))
    assert calls == ([(2, 3, 3)] if enabled else [])  # the refined winner of each of the 2 instances
    assert torch.isfinite(estimate.rotation).all() and torch.isfinite(estimate.translation).all()
