"""Pose/size hypothesis selection by Chamfer distance (paper Eq. 12-14), batched over all pairs.

Each instance k has G pose hypotheses (R_i, t_i) and G scale hypotheses s_j (one per
icosahedral group element). The canonical shape X_k is posed by every pair (i, j) as
P^(i,j) = s_j * X_k R_i^T + t_i (points as rows: R acts on each point) and compared with the
observed partial cloud by the bidirectional squared Chamfer distance of Eq. 13; the pair with
the smallest distance wins (Eq. 14).

All G x G pairs cost G^2 * M * N distance evaluations per instance; ``pairing="diagonal"``
scores only i = j (each group element's own pose and scale), G times cheaper, for CPU budgets.
Padding masks keep instances with different point counts in one batch.
"""

from __future__ import annotations

import dataclasses

import torch

from selfsrpe.model.pose_score import ScoreConfig, visible_score


@dataclasses.dataclass
class Selection:
    """Chosen hypotheses per instance: (K,) indices, (K, 3, 3), (K, 3), (K,), and (K,) distances."""

    pose_index: torch.Tensor
    scale_index: torch.Tensor
    rotation: torch.Tensor
    translation: torch.Tensor
    scale: torch.Tensor
    distance: torch.Tensor


def chamfer_squared(posed: torch.Tensor, observed: torch.Tensor, observed_mask: torch.Tensor | None = None,
                    chunk: int = 64) -> torch.Tensor:
    """Eq. 13 for a batch of hypotheses: sum of squared NN distances in both directions.

    Args:
        posed: (K, H, M, 3) posed shapes (H hypotheses per instance).
        observed: (K, N, 3) observed clouds; observed_mask (K, N) bool of valid points.
    Returns:
        (K, H) distances; the sums run over the valid points only.
    """
    k, h, m, _ = posed.shape
    # Distances do not change under a common shift; centring on the observation keeps the
    # matmul form below from losing float32 precision to a large camera-frame offset.
    weight = torch.ones(observed.shape[:2], dtype=observed.dtype, device=observed.device) if observed_mask is None \
        else observed_mask.to(observed.dtype)
    centre = (observed * weight[..., None]).sum(1) / weight.sum(1, keepdim=True).clamp_min(1.0)
    observed = observed - centre[:, None]
    posed = posed - centre[:, None, None]
    out = []
    for start in range(0, h, chunk):  # bounded memory: chunk x M x N distances at a time
        p = posed[:, start:start + chunk]
        # |p - o|^2 by the matmul form (several times faster than broadcasting the differences).
        d = (p.pow(2).sum(-1, keepdim=True) + observed.pow(2).sum(-1)[:, None, None, :]
             - 2.0 * torch.einsum("khmi,kni->khmn", p, observed)).clamp_min(0.0)  # (K, h, M, N)
        if observed_mask is not None:
            d = d.masked_fill(~observed_mask[:, None, None, :], float("inf"))
        shape_to_obs = d.min(dim=3).values.sum(-1)
        obs_to_shape = d.min(dim=2).values
        if observed_mask is not None:
            obs_to_shape = obs_to_shape.masked_fill(~observed_mask[:, None, :], 0.0)
        out.append(shape_to_obs + obs_to_shape.sum(-1))
    return torch.cat(out, dim=1)


def pose_shapes(shapes: torch.Tensor, rotations: torch.Tensor, translations: torch.Tensor, scales: torch.Tensor
                ) -> torch.Tensor:
    """Eq. 12: (K, M, 3) canonical shapes posed by (K, H, 3, 3), (K, H, 3), (K, H) -> (K, H, M, 3)."""
    rotated = torch.einsum("khij,kmj->khmi", rotations, shapes)
    return scales[..., None, None] * rotated + translations[:, :, None, :]


def score_pairs(shapes: torch.Tensor, rotations: torch.Tensor, translations: torch.Tensor, scales: torch.Tensor,
                observed: torch.Tensor, observed_mask: torch.Tensor | None = None, pairing: str = "all",
                score: ScoreConfig | None = None, up: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Scores (K, P) of every (pose, scale) pair and the pairs' pose and scale indices (P,).

    Arguments as ``select_hypotheses``.
    """
    k, g = scales.shape
    if pairing == "all":
        pose_idx = torch.arange(g, device=shapes.device).repeat_interleave(g)
        scale_idx = torch.arange(g, device=shapes.device).repeat(g)
    elif pairing == "diagonal":
        pose_idx = scale_idx = torch.arange(g, device=shapes.device)
    else:
        raise ValueError(f"unknown pairing {pairing!r}; accepted: all, diagonal")
    posed = pose_shapes(shapes, rotations[:, pose_idx], translations[:, pose_idx], scales[:, scale_idx])
    if score is None or score.kind == "chamfer":
        dist = chamfer_squared(posed, observed, observed_mask)
    else:
        mask = observed_mask if observed_mask is not None else torch.ones(observed.shape[:2], dtype=torch.bool,
                                                                          device=observed.device)
        dist = visible_score(posed, scales[:, scale_idx], observed, mask, score, rotations[:, pose_idx], up)
    return dist, pose_idx, scale_idx


def select_hypotheses(shapes: torch.Tensor, rotations: torch.Tensor, translations: torch.Tensor,
                      scales: torch.Tensor, observed: torch.Tensor, observed_mask: torch.Tensor | None = None,
                      pairing: str = "all", score: ScoreConfig | None = None, up: torch.Tensor | None = None
                      ) -> Selection:
    """Choose each instance's (pose, scale) pair with the smallest Chamfer distance to its cloud.

    Args:
        shapes: (K, M, 3) reconstructed canonical shapes (NOCS frame).
        rotations: (K, G, 3, 3), translations (K, G, 3): the pose hypotheses.
        scales: (K, G) scale hypotheses (metres).
        observed: (K, N, 3) partial clouds (camera frame), observed_mask (K, N).
        pairing: "all" scores the G x G pairs of Eq. 14, "diagonal" only i = j.
        score: None or kind "chamfer" is Eq. 13; kind "visible" is ``pose_score.visible_score``
            (visible surface, truncated means, optional upright term with ``up`` (K, 3), the
            world's up axis in the camera frame). ``distance`` holds whichever was minimised.
    """
    dist, pose_idx, scale_idx = score_pairs(shapes, rotations, translations, scales, observed, observed_mask,
                                            pairing, score, up)
    return selection_from_scores(dist, pose_idx, scale_idx, rotations, translations, scales)


def selection_from_scores(dist: torch.Tensor, pose_idx: torch.Tensor, scale_idx: torch.Tensor,
                          rotations: torch.Tensor, translations: torch.Tensor, scales: torch.Tensor) -> Selection:
    """The best pair of each instance from ``score_pairs``' output (K, P), (P,), (P,) and the
    hypotheses (K, G, 3, 3), (K, G, 3), (K, G) it scored."""
    best = dist.argmin(dim=1)
    rows = torch.arange(scales.shape[0], device=dist.device)
    pi, si = pose_idx[best], scale_idx[best]
    return Selection(pose_index=pi, scale_index=si, rotation=rotations[rows, pi], translation=translations[rows, pi],
                     scale=scales[rows, si], distance=dist[rows, best])
