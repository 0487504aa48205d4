"""What the shape diffusion diffuses: the points themselves, or their deformation from the prior.

The paper's reverse process "maintains the shape prior P_r fixed and diffuses only the deformation
part of inter-category shape variation" (Sec. 3.3), yet writes the forward process on the point
positions x. ``ShapeSpace`` gives both readings one interface, so the loss and the samplers do not
care which one a network was trained in:

- ``positions`` (the written equations; every checkpoint before this option): z = x. Sampling
  starts from the prior's forward marginal (``selfsrpe.diffusion.sampler.initial_points``).
- ``deformation`` (ours): each point x_i has an anchor a_i on the prior and z_i = (x_i - a_i) / sigma,
  sigma = ``DenoiserConfig.deformation_scale`` (NOCS units), so z is about unit-sized. Training
  anchors are the nearest prior point of each target point; sampling anchors are the prior's own
  points, from z_T ~ q(z_T | z_0 = 0), the forward marginal of "no deformation". The network sees the
  positions a + sigma z (the pyramid's balls and radii keep their meaning, since the points stay
  within a few sigma of the prior's surface) and z itself as extra per-point inputs. An error in the
  predicted noise now reaches x scaled by sigma: at high t the x0 estimate stays near the prior
  instead of anywhere in the unit ball.

Shapes: (B, M, 3) points and anchors, (B, Nr, 3) priors, NOCS frame.
"""

from __future__ import annotations

import torch

from selfsrpe.diffusion.schedule import VarianceSchedule
from selfsrpe.model.point_ops import gather_points, interpolate, knn

SHAPE_SPACES = ("positions", "deformation")


class ShapeSpace:
    """The map between the diffused variable z and the canonical points x (see the module docstring)."""

    def __init__(self, kind: str, scale: float):
        if kind not in SHAPE_SPACES:
            raise ValueError(f"unknown shape space {kind!r}; accepted: {', '.join(SHAPE_SPACES)}")
        if not scale > 0:
            raise ValueError(f"the deformation scale must be > 0, got {scale}")
        self.kind, self.scale = kind, float(scale)

    @property
    def anchored(self) -> bool:
        return self.kind == "deformation"

    def target_anchors(self, x0: torch.Tensor, priors: torch.Tensor) -> torch.Tensor | None:
        """The anchors of training targets x0: each point's nearest prior point (None for positions)."""
        if not self.anchored:
            return None
        idx, _ = knn(x0, priors, 1)
        return gather_points(priors, idx[..., 0])

    def sample_anchors(self, priors: torch.Tensor, count: int) -> torch.Tensor | None:
        """The anchors of ``count`` sampled points: the prior's first ``count`` points, cycled if it
        has fewer (a batch's priors are already a random resample), or None for positions."""
        if not self.anchored:
            return None
        reps = -(-count // priors.shape[1])
        return priors.repeat(1, reps, 1)[:, :count] if reps > 1 else priors[:, :count]

    def to_z(self, x: torch.Tensor, anchors: torch.Tensor | None) -> torch.Tensor:
        return x if anchors is None else (x - anchors) / self.scale

    def to_x(self, z: torch.Tensor, anchors: torch.Tensor | None) -> torch.Tensor:
        return z if anchors is None else anchors + self.scale * z

    def start(self, schedule: VarianceSchedule, anchors: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """z_T ~ q(z_T | z_0 = 0) for the anchored space: sqrt(1 - alpha_bar_T) eps, (B, M, 3)."""
        noise = torch.randn(anchors.shape, generator=generator, device=generator.device).to(anchors.device)
        t = torch.full((anchors.shape[0],), schedule.num_steps, dtype=torch.long, device=anchors.device)
        return schedule.q_sample(torch.zeros_like(anchors), t, noise)

    def carry(self, shapes: torch.Tensor, anchors: torch.Tensor, dense: torch.Tensor, neighbours: int = 3
              ) -> torch.Tensor:
        """The dense prior (B, D, 3) moved by the deformation of the sampled ``shapes`` (B, M, 3) at
        their ``anchors`` (B, M, 3), interpolated (inverse distance, ``neighbours`` nearest anchors):
        a reconstruction as dense as the prior itself, since the sampler only moves M of its points."""
        return dense + interpolate(anchors, shapes - anchors, dense, neighbours)
