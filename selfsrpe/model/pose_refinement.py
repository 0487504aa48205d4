"""Test-time refinement: continue minimising the selection score from the best hypotheses.

Eq. 14 picks the best of the G x G hypothesis pairs; the hypotheses are only as precise as the
pose head. Here the ``top_k`` best pairs of each instance are refined by gradient descent on the
same score that selected them (``pose_score.visible_score`` with the reconstructed shape, its
upright term included) over a rotation increment (axis-angle, applied on the left), a translation
increment (in RMS radii of the cloud) and a log-scale increment; the visibility mask is recomputed
at every step (held fixed within it). The refined pair with the lowest score wins. This is our
addition (docs/training.md); ``steps = 0`` is the paper's selection.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from simgen.config import ConfigError
from selfsrpe.geometry.transforms import HALF_TURNS, rotation_about_y, skew_torch
from selfsrpe.model.pose_score import ScoreConfig, visible_score


@dataclasses.dataclass(frozen=True)
class RefinementConfig:
    """steps: gradient steps (0 = off); top_k: hypotheses refined per instance; learning_rate: Adam's;
    refine_scale: also refine the scale (off: the scale head's value is kept).

    Where the starts come from (``SelfSRPE.estimate``): distinct_poses false takes the ``top_k``
    best (pose, scale) pairs, which are often one rotation with neighbouring scales; true takes the
    best pair of each of the ``top_k`` best *rotations*. yaw_candidates n > 1 also tries each start
    turned about its own NOCS y axis by 360°/n steps (the object's centre fixed), scores them all
    with the selection score and keeps the ``top_k`` best as the starts (0 or 1: off).

    half_turn_restarts: after the refinement, refine its winner once more from itself and from its
    half turns about its own NOCS x, y and z axes (``HALF_TURNS``, the object's centre fixed), the
    same number of steps, and keep the best of the four (``half_turn_restart``). On 20 pile resets
    (``scripts/pose_ambiguity.py``, docs/grasping.md) it put 19 of the 70 estimates more than 45°
    off right (upside-down bowls and bottles the most) and made 10 right ones wrong; in the grasp
    benchmark it gained nothing (pile, seed 1: 25.6 % against 27.2 %). Off by default: it doubles
    the refinement's cost.
    """

    steps: int = 0
    top_k: int = 4
    learning_rate: float = 0.02
    refine_scale: bool = True
    distinct_poses: bool = False
    yaw_candidates: int = 0
    half_turn_restarts: bool = False

    def __post_init__(self) -> None:
        if self.steps < 0 or self.top_k < 1 or self.learning_rate <= 0 or self.yaw_candidates < 0:
            raise ConfigError(f"refinement: need steps >= 0, top_k >= 1, learning_rate > 0, yaw_candidates >= 0, "
                              f"got {self}")


def _exp_so3(w: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle vectors -> (..., 3, 3) rotations (Rodrigues, smooth at 0)."""
    theta2 = (w * w).sum(-1, keepdim=True)[..., None]
    theta = theta2.clamp_min(1e-12).sqrt()
    K = skew_torch(w)
    small = theta2 < 1e-8
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2.clamp_min(1e-12))
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(K.shape)
    return eye + a * K + b * (K @ K)


def refine_poses(shapes: torch.Tensor, rotations: torch.Tensor, translations: torch.Tensor, scales: torch.Tensor,
                 observed: torch.Tensor, mask: torch.Tensor, score: ScoreConfig, up: torch.Tensor | None,
                 config: RefinementConfig) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Refine H candidate poses per instance and keep each instance's best.

    Args:
        shapes: (K, M, 3) canonical shapes (NOCS); rotations (K, H, 3, 3), translations (K, H, 3) m,
            scales (K, H) m: the candidates; observed (K, N, 3), mask (K, N); up (K, 3) or None.
    Returns:
        rotation (K, 3, 3), translation (K, 3), scale (K,), score (K,) of the best refined candidate.
    """
    k, h = scales.shape
    w = mask.to(observed.dtype)
    centre = (observed * w[..., None]).sum(1) / w.sum(1, keepdim=True).clamp_min(1.0)
    rms = ((((observed - centre[:, None]) ** 2).sum(-1) * w).sum(1) / w.sum(1).clamp_min(1.0)).sqrt().clamp_min(1e-6)
    omega = torch.zeros(k, h, 3, dtype=observed.dtype, requires_grad=True)
    delta = torch.zeros(k, h, 3, dtype=observed.dtype, requires_grad=True)
    log_s = torch.zeros(k, h, dtype=observed.dtype, requires_grad=True)
    optimiser = torch.optim.Adam([omega, delta, log_s] if config.refine_scale else [omega, delta],
                                 lr=config.learning_rate)

    def current():
        R = _exp_so3(omega) @ rotations
        t = translations + delta * rms[:, None, None]
        s = scales * log_s.exp()
        return R, t, s

    def evaluate(R, t, s):
        posed = s[..., None, None] * torch.einsum("khij,kmj->khmi", R, shapes) + t[:, :, None, :]
        return visible_score(posed, s, observed, mask, score, R, up)

    with torch.enable_grad():
        for _ in range(config.steps):
            optimiser.zero_grad()
            values = evaluate(*current())
            values.sum().backward()
            optimiser.step()
    with torch.no_grad():
        R, t, s = current()
        values = evaluate(R, t, s)
        best = values.argmin(1)
        rows = torch.arange(k)
        return R[rows, best], t[rows, best], s[rows, best], values[rows, best]


def refinement_starts(dist: torch.Tensor, pose_idx: torch.Tensor, scale_idx: torch.Tensor, rotations: torch.Tensor,
                      translations: torch.Tensor, scales: torch.Tensor, config: RefinementConfig,
                      score_candidates) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The (K, k, 3, 3), (K, k, 3), (K, k) starts of ``refine_poses`` from the pair scores of
    ``score_pairs`` (``dist`` (K, P), ``pose_idx``/``scale_idx`` (P,)) and the hypotheses (K, G, ...).

    ``score_candidates(R, t, s) -> (K, H)`` scores candidate poses (K, H, 3, 3), (K, H, 3), (K, H)
    with the selection score; it is called only with ``config.yaw_candidates`` > 1.
    """
    k_inst, g = scales.shape
    rows = torch.arange(k_inst)[:, None]
    if config.distinct_poses:
        # the best pair of every rotation, then the top_k rotations
        best = torch.full((k_inst, g), float("inf"), dtype=dist.dtype)
        best = best.scatter_reduce(1, pose_idx.expand(k_inst, -1), dist, reduce="amin")
        top_pose = best.topk(min(config.top_k, g), dim=1, largest=False).indices  # (K, k)
        masked = torch.where(pose_idx[None, None, :] == top_pose[..., None], dist[:, None, :], float("inf"))
        pair = masked.argmin(2)  # (K, k): each chosen rotation's best pair
    else:
        pair = dist.topk(min(config.top_k, dist.shape[1]), dim=1, largest=False).indices
    R, t, s = rotations[rows, pose_idx[pair]], translations[rows, pose_idx[pair]], scales[rows, scale_idx[pair]]
    if config.yaw_candidates > 1:
        n = config.yaw_candidates
        turns = torch.as_tensor(rotation_about_y(np.arange(n) * (2 * np.pi / n)), dtype=R.dtype)  # (n, 3, 3)
        R = (R[:, :, None] @ turns[None, None]).flatten(1, 2)  # (K, k n, 3, 3): R Ry, about the object's y
        t = t.repeat_interleave(n, dim=1)
        s = s.repeat_interleave(n, dim=1)
        keep = score_candidates(R, t, s).topk(min(config.top_k, R.shape[1]), dim=1, largest=False).indices
        R, t, s = R[rows, keep], t[rows, keep], s[rows, keep]
    return R, t, s


def half_turn_restart(shapes: torch.Tensor, rotation: torch.Tensor, translation: torch.Tensor, scale: torch.Tensor,
                      observed: torch.Tensor, mask: torch.Tensor, score: ScoreConfig, up: torch.Tensor | None,
                      config: RefinementConfig) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``refine_poses`` from each refined pose (K, 3, 3), (K, 3), (K,) and its three half turns about
    its own NOCS axes (``R @ H``: the box centre stays); the same returns as ``refine_poses``."""
    turns = torch.as_tensor(HALF_TURNS, dtype=rotation.dtype)
    n = len(turns)
    starts = rotation[:, None] @ turns[None]  # (K, 4, 3, 3)
    return refine_poses(shapes, starts, translation[:, None].expand(-1, n, -1).contiguous(),
                        scale[:, None].expand(-1, n).contiguous(), observed, mask, score, up, config)
