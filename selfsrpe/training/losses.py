"""The loss of one step as an ``nn.Module`` (what DistributedDataParallel wraps).

``TrainingLoss(model)(step_batch, weights)`` returns the weighted total and the per-term values.
Every term is a sum over the batch's slots divided by the *global* number of slots of its kind
(``counts``), so the losses of the processes of a distributed run add up to the loss of the whole
batch and their averaged gradients (DDP divides by the world size; we multiply the total by it) are
the gradients of one process on the whole batch.
"""

from __future__ import annotations

import torch
from torch import nn

from selfsrpe.data.batching import InstanceBatch
from selfsrpe.model.network import Hypotheses, SelfSRPE
from selfsrpe.training.batches import StepBatch
from selfsrpe.training.config import LossWeights
from selfsrpe.training.objectives import (diffusion_loss, fit_stretch, observed_score_loss,
                                          render_pose_loss)


RENDER_PARTS = ("rotation", "translation", "scale")  # the terms of objectives.render_pose_loss, in its order


def _rows(hyp: Hypotheses, rows: torch.Tensor) -> Hypotheses:
    return Hypotheses(rotations=hyp.rotations[rows], translations=hyp.translations[rows], scales=hyp.scales[rows])


class TrainingLoss(nn.Module):
    """Wraps the network; forward computes one step's loss (see the module docstring)."""

    def __init__(self, model: SelfSRPE, assign_angle_deg: float, world_size: int = 1, score_points: int = 0,
                 shape_fit_bounds: tuple[float, float] = (0.7, 1.45)):
        super().__init__()
        self.shape_fit_bounds = tuple(shape_fit_bounds)
        self.score_points = score_points
        self.model = model
        self.assign_angle = float(torch.deg2rad(torch.tensor(assign_angle_deg)))
        self.world_size = world_size

    def forward(self, sb: StepBatch, weights: LossWeights, counts: dict[str, int],
                generator: torch.Generator | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        model = self.model
        batch: InstanceBatch = sb.batch
        terms: dict[str, torch.Tensor] = {}
        zero = batch.points.sum() * 0.0
        need_encoder = weights.render_pose > 0 or weights.observed_score > 0 or model.refined is not None
        encoded = hyp = None
        if need_encoder:
            encoded, centroid, extent = model.encode(batch, generator)
            hyp = model.hypotheses(encoded, centroid, extent)
        winner = None
        if weights.render_pose > 0:
            rows = torch.nonzero(sb.labelled).flatten()
            if len(rows):
                parts = render_pose_loss(_rows(hyp, rows), model.pose_head.group_rotations, sb.rotation[rows],
                                         sb.translation[rows], sb.scale[rows], sb.symmetric[rows], extent[rows],
                                         self.assign_angle)
                for name, value in parts.items():
                    terms[f"render_{name}"] = value.sum() / max(counts["labelled"], 1)
                terms["render_pose"] = sum(terms[f"render_{n}"] for n in parts)
            else:  # the same names as a process with self-renders: the trainer all-reduces them by name
                terms.update({f"render_{n}": zero for n in RENDER_PARTS}, render_pose=zero)
        if weights.observed_score > 0 or model.refined is not None:
            rows = torch.nonzero(sb.observed).flatten()
            if len(rows):
                n = self.score_points or batch.points.shape[1]
                # the first n of the (randomly drawn) points: padding sits last, so valid points come first
                best, winner = observed_score_loss(_rows(hyp, rows), batch.priors[rows, :n], batch.points[rows, :n],
                                                   batch.mask[rows, :n], sb.up[rows], model.config.score)
                terms["observed_score"] = best.sum() / max(counts["observed"], 1)
            else:
                terms["observed_score"] = zero
        if weights.diffusion > 0:
            x0 = torch.where(sb.labelled[:, None, None], sb.shape, sb.stretched_prior)
            latent = None
            if model.refined is not None:
                latent = model.latent_code(encoded)
                rows = torch.nonzero(sb.observed & ~sb.labelled).flatten()
                if len(rows) and winner is not None:
                    # winner is indexed over the observed rows: each row's position among them
                    w = winner[torch.searchsorted(torch.nonzero(sb.observed).flatten(), rows)]
                    R = hyp.rotations[rows, w].detach()
                    t = hyp.translations[rows, w].detach()
                    s = hyp.scales[rows, w].detach()
                    canonical = torch.einsum("kji,knj->kni", R, batch.points[rows] - t[:, None]) / s[:, None, None]
                    fitted = fit_stretch(canonical, batch.mask[rows], _unit(batch.priors[rows], x0.shape[1]),
                                         bounds=self.shape_fit_bounds)
                    x0 = x0.clone()
                    x0[rows] = fitted
            terms["diffusion"] = diffusion_loss(model, x0, batch.priors, latent, sb.timestep, sb.noise).sum() \
                / max(counts["all"], 1)
        total = zero
        for name in ("diffusion", "render_pose", "observed_score"):
            weight = getattr(weights, name)
            if weight > 0 and name in terms:
                total = total + weight * terms[name]
        return total * self.world_size, {k: v.detach() for k, v in terms.items()}


def _unit(priors: torch.Tensor, count: int) -> torch.Tensor:
    """The first ``count`` rows of each (already randomly resampled) prior, repeated if fewer."""
    if priors.shape[1] >= count:
        return priors[:, :count]
    reps = -(-count // priors.shape[1])
    return priors.repeat(1, reps, 1)[:, :count]
