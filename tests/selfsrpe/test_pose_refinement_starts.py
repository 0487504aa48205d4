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
