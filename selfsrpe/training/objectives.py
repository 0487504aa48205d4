"""The training terms (docs/training.md): the paper's ε-loss and our pose/size objective.

- ``diffusion_loss``: Eq. L-pre / L-all, mean squared error of the predicted noise.
- ``render_pose_loss``: on self-renders (known pose): the hypotheses whose group element lies
  within ``assign_angle`` of the true rotation (and always the nearest) regress to the truth —
  rotation (Frobenius distance; for y-symmetric categories only the y axis), translation in RMS
  radii of the cloud, log scale.
- ``observed_score_loss``: on observed clouds (no label): the prior posed by each hypothesis is
  scored against the cloud by ``pose_score.visible_score`` and the best score is minimised
  (winner-take-all, as equi-pose; only the winner gets gradient). The same score selects at inference.
- ``fit_stretch``: the refine phase's shape target for an observed instance: the prior stretched
  per axis to fit the cloud mapped into the NOCS frame by the winning hypothesis.
"""

from __future__ import annotations

import torch

from selfsrpe.model.hypotheses import pose_shapes
from selfsrpe.model.network import Hypotheses, SelfSRPE
from selfsrpe.model.pose_score import ScoreConfig, visible_score


def diffusion_loss(model: SelfSRPE, x0: torch.Tensor, priors: torch.Tensor, latent: torch.Tensor | None,
                   timestep: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """(B,) ε-losses (squared error summed over xyz, mean over points) for (B, M, 3) targets x0
    (NOCS frame) with (B, Nr, 3) priors, at timesteps (B,) with noise (B, M, 3) drawn per slot,
    in the network's shape space (positions or deformations, ``selfsrpe.diffusion.shape_space``)."""
    return (model.noise_prediction(x0, timestep, noise, priors, latent) - noise).pow(2).sum(-1).mean(-1)


def anchor_angles(group_rotations: torch.Tensor, rotation: torch.Tensor, symmetric: torch.Tensor) -> torch.Tensor:
    """(B, G) angles (rad) between each group element (G, 3, 3) and the true rotations (B, 3, 3);
    for y-symmetric instances (``symmetric`` (B,) bool) the angle between the y axes."""
    g = group_rotations.to(rotation.dtype)
    cos_full = ((torch.einsum("gij,bij->bg", g, rotation) - 1) / 2).clamp(-1, 1)
    cos_y = torch.einsum("gi,bi->bg", g[:, :, 1], rotation[:, :, 1]).clamp(-1, 1)
    return torch.where(symmetric[:, None], cos_y, cos_full).acos()


def render_pose_loss(hyp: Hypotheses, group_rotations: torch.Tensor, rotation: torch.Tensor,
                     translation: torch.Tensor, scale: torch.Tensor, symmetric: torch.Tensor, extent: torch.Tensor,
                     assign_angle: float) -> dict[str, torch.Tensor]:
    """Regression of the assigned hypotheses to a known pose; (B,) terms 'rotation', 'translation', 'scale'.

    Args:
        hyp: the network's hypotheses for B instances (rotations (B, G, 3, 3), translations (B, G, 3) m,
            scales (B, G) m). group_rotations: (G, 3, 3) the elements they start from.
        rotation, translation, scale: the true pose (B, 3, 3), (B, 3) m, (B,) m; symmetric (B,) bool.
        extent: (B,) RMS radius of each cloud (translation errors are measured in it).
    """
    angles = anchor_angles(group_rotations, rotation, symmetric)  # (B, G)
    nearest = angles.argmin(1)
    assigned = angles <= assign_angle
    assigned[torch.arange(len(nearest)), nearest] = True
    weight = assigned.to(rotation.dtype)
    weight = weight / weight.sum(1, keepdim=True)
    full = (hyp.rotations - rotation[:, None]).pow(2).sum((-1, -2)).clamp_min(1e-12).sqrt()
    y_only = (hyp.rotations[..., :, 1] - rotation[:, None, :, 1]).pow(2).sum(-1).clamp_min(1e-12).sqrt()
    rot = torch.where(symmetric[:, None], y_only, full)
    trans = (hyp.translations - translation[:, None]).norm(dim=-1) / extent[:, None]
    log_scale = (hyp.scales.clamp_min(1e-6).log() - scale.log()[:, None]).abs()
    return {"rotation": (rot * weight).sum(1), "translation": (trans * weight).sum(1),
            "scale": (log_scale * weight).sum(1)}


def observed_score_loss(hyp: Hypotheses, shapes: torch.Tensor, observed: torch.Tensor, mask: torch.Tensor,
                        up: torch.Tensor | None, score: ScoreConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Winner-take-all score over the G hypotheses (each element's pose with its own scale).

    shapes: (B, M, 3) canonical shapes posed (here: the priors); observed (B, N, 3), mask (B, N);
    up: (B, 3) world up in the camera frame (for the upright term) or None.
    Returns the (B,) best scores (differentiable) and the (B,) winning hypothesis indices.
    """
    posed = pose_shapes(shapes, hyp.rotations, hyp.translations, hyp.scales)
    values = visible_score(posed, hyp.scales, observed, mask, score, hyp.rotations, up)  # (B, G)
    best, winner = values.min(1)
    return best, winner


@torch.no_grad()
def fit_stretch(canonical: torch.Tensor, mask: torch.Tensor, prior: torch.Tensor, iterations: int = 6,
                bounds: tuple[float, float] = (0.7, 1.45)) -> torch.Tensor:
    """The prior stretched per axis (and shifted) to fit a canonicalised partial cloud, re-normalised.

    canonical: (B, N, 3) observed points mapped into the NOCS frame by the estimated pose, mask (B, N);
    prior: (B, M, 3). Alternates nearest prior points and a per-axis least-squares fit
    q ~ d * p + b; d is kept within ``bounds``. Returns (B, M, 3) shapes in the NOCS convention
    (bounding-box centre at the origin, diagonal 1).
    """
    b = prior.shape[0]
    d = torch.ones(b, 3, dtype=prior.dtype)
    shift = torch.zeros(b, 3, dtype=prior.dtype)
    w = mask.to(prior.dtype)[..., None]
    n = w.sum(1).clamp_min(1.0)
    for _ in range(iterations):
        shaped = prior * d[:, None] + shift[:, None]
        nearest = torch.cdist(canonical, shaped).argmin(2)  # (B, N)
        p = torch.gather(prior, 1, nearest[..., None].expand(-1, -1, 3))
        pm, qm = (p * w).sum(1) / n, (canonical * w).sum(1) / n
        cov = (((p - pm[:, None]) * (canonical - qm[:, None])) * w).sum(1)
        var = (((p - pm[:, None]) ** 2) * w).sum(1).clamp_min(1e-9)
        d = (cov / var).clamp(*bounds)
        shift = qm - d * pm
    shape = prior * d[:, None]
    lo, hi = shape.min(1).values, shape.max(1).values
    return (shape - ((lo + hi) / 2)[:, None]) / (hi - lo).norm(dim=-1).clamp_min(1e-9)[:, None, None]

