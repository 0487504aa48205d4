"""Reverse-diffusion samplers over an ε-network, kept apart from the schedule and the network.

``eps_fn(x_t, t) -> eps`` is any callable predicting the noise of (B, N, 3) points at (B,)
integer timesteps; the conditioning (prior, observation latent) lives inside it. The prior is
never changed by sampling: only the instance points x are diffused.

How sampling starts. With the default schedule alpha_bar_T ~ 0.08, so the forward process never
reaches N(0, I): a network trained on x_T = sqrt(alpha_bar_T) x_0 + sqrt(1 - alpha_bar_T) eps
has never seen pure noise. We therefore start from the forward marginal of the category prior,
x_T = sqrt(alpha_bar_T) prior + sqrt(1 - alpha_bar_T) eps — exactly q(x_T | x_0) for an instance
shaped like its prior, so only the instance-to-prior deformation remains to be recovered, as the
paper's "diffuse only the deformation part" asks. ``start="noise"`` gives the textbook N(0, I)
start for comparison.

Randomness is explicit: every draw comes from the ``torch.Generator`` passed in (a CPU generator
seeds a model on any device); a missing one is an error, never torch's global generator. Only
DDIM with ``eta = 0`` draws nothing after x_T and may go without one.
"""

from __future__ import annotations

from typing import Callable

import torch

from selfsrpe.diffusion.schedule import VarianceSchedule
from selfsrpe.randomness import require_generator

EpsFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def _draw(kind, *args, generator: torch.Generator, device: torch.device, caller: str) -> torch.Tensor:
    """``torch.randn`` / ``torch.randint`` drawn on the generator's device, then moved to ``device``,
    so a CPU generator seeds a model on any device. ``generator`` None is an error naming ``caller``."""
    generator = require_generator(generator, caller)
    return kind(*args, generator=generator, device=generator.device).to(device)


def initial_points(schedule: VarianceSchedule, prior_points: torch.Tensor, num_points: int, start: str,
                   generator: torch.Generator) -> torch.Tensor:
    """x_T of shape (B, num_points, 3) from (B, Nr, 3) priors (``start``: "prior" or "noise")."""
    if start not in ("prior", "noise"):
        raise ValueError(f"unknown start {start!r}; accepted: prior, noise")
    b = prior_points.shape[0]
    noise = _draw(torch.randn, (b, num_points, 3), generator=generator, device=prior_points.device,
                  caller="initial_points")
    if start == "noise":
        return noise
    idx = _draw(torch.randint, 0, prior_points.shape[1], (b, num_points), generator=generator,
                device=prior_points.device, caller="initial_points")
    x0 = torch.gather(prior_points, 1, idx.unsqueeze(-1).expand(-1, -1, 3))
    t = torch.full((b,), schedule.num_steps, dtype=torch.long, device=prior_points.device)
    return schedule.q_sample(x0, t, noise)


@torch.no_grad()
def ddpm_step(schedule: VarianceSchedule, eps_fn: EpsFn, x_t: torch.Tensor, t: int,
              generator: torch.Generator) -> torch.Tensor:
    """One ancestral step x_t -> x_{t-1} (Alg. 2 of the paper), sigma_t^2 = beta tilde_t."""
    require_generator(generator, "ddpm_step")
    b = x_t.shape[0]
    tt = torch.full((b,), t, dtype=torch.long, device=x_t.device)
    eps = eps_fn(x_t, tt)
    alpha, alpha_bar, beta = schedule.alphas[t], schedule.alpha_bars[t], schedule.betas[t]
    mean = (x_t - beta / (1.0 - alpha_bar).sqrt() * eps) / alpha.sqrt()
    if t == 1:
        return mean
    z = _draw(torch.randn, x_t.shape, generator=generator, device=x_t.device, caller="ddpm_step")
    return mean + schedule.posterior_variance[t].sqrt() * z


@torch.no_grad()
def sample_ddpm(schedule: VarianceSchedule, eps_fn: EpsFn, x_T: torch.Tensor,
                generator: torch.Generator) -> torch.Tensor:
    """The full T-step ancestral sampler from x_T; returns x_0."""
    require_generator(generator, "sample_ddpm")
    x = x_T
    for t in range(schedule.num_steps, 0, -1):
        x = ddpm_step(schedule, eps_fn, x, t, generator)
    return x


def ddim_timesteps(num_steps: int, fast_steps: int) -> list[int]:
    """Decreasing sub-sequence of 1..T with ``fast_steps`` entries, starting at T."""
    if not 1 <= fast_steps <= num_steps:
        raise ValueError(f"fast_steps must be in 1..{num_steps}, got {fast_steps}")
    ts = torch.linspace(num_steps, 1, fast_steps).round().long().tolist()
    return sorted(set(ts), reverse=True)


@torch.no_grad()
def sample_ddim(schedule: VarianceSchedule, eps_fn: EpsFn, x_T: torch.Tensor, fast_steps: int = 10,
                eta: float = 0.0, generator: torch.Generator | None = None) -> torch.Tensor:
    """Few-step DDIM sampler (Song et al. 2021) over the same trained ε-network; eta = 0 is deterministic.

    ``generator`` is required when ``eta > 0`` (each step then adds noise).
    """
    if eta > 0:
        require_generator(generator, f"sample_ddim with eta = {eta}")
    ts = ddim_timesteps(schedule.num_steps, fast_steps)
    x = x_T
    b = x.shape[0]
    for i, t in enumerate(ts):
        t_prev = ts[i + 1] if i + 1 < len(ts) else 0
        ab, ab_prev = schedule.alpha_bars[t], schedule.alpha_bars[t_prev]
        eps = eps_fn(x, torch.full((b,), t, dtype=torch.long, device=x.device))
        x0 = (x - (1 - ab).sqrt() * eps) / ab.sqrt()
        sigma = eta * ((1 - ab_prev) / (1 - ab) * (1 - ab / ab_prev)).sqrt()
        direction = (1 - ab_prev - sigma**2).clamp(min=0).sqrt() * eps
        x = ab_prev.sqrt() * x0 + direction
        if eta > 0 and t_prev > 0:
            x = x + sigma * _draw(torch.randn, x.shape, generator=generator, device=x.device, caller="sample_ddim")
    return x
