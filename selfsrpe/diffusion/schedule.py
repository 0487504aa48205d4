"""The DDPM variance schedule and the forward (noising) process.

Defaults follow the paper: T = 100 steps, beta linear from 1e-4 to 0.05. With these values
alpha_bar_T = prod(1 - beta_t) ~ 0.08, so x_T = sqrt(0.08) x_0 + sqrt(0.92) eps still carries
about 29 % of the signal amplitude: x_T is *not* pure noise. ``simgen``'s priors make a natural
start instead (see ``selfsrpe.diffusion.sampler``).
"""

from __future__ import annotations

import dataclasses

import torch

from selfsrpe.randomness import require_generator


@dataclasses.dataclass(frozen=True)
class ScheduleConfig:
    num_steps: int = 100
    beta_start: float = 1e-4
    beta_end: float = 0.05

    def __post_init__(self) -> None:
        if not 0 < self.beta_start <= self.beta_end < 1:
            raise ValueError(f"need 0 < beta_start <= beta_end < 1, got {self.beta_start}, {self.beta_end}")
        if self.num_steps < 1:
            raise ValueError(f"num_steps must be >= 1, got {self.num_steps}")


class VarianceSchedule(torch.nn.Module):
    """Buffers indexed by t = 1..T (index 0 is t = 0: beta 0, alpha_bar 1).

    Attributes (tensors of shape (T + 1,)): betas, alphas, alpha_bars, posterior_variance
    (beta tilde_t = (1 - alpha_bar_{t-1}) / (1 - alpha_bar_t) * beta_t).
    """

    def __init__(self, config: ScheduleConfig = ScheduleConfig()):
        super().__init__()
        self.config = config
        betas = torch.cat([torch.zeros(1, dtype=torch.float64),
                           torch.linspace(config.beta_start, config.beta_end, config.num_steps, dtype=torch.float64)])
        alphas = 1.0 - betas
        alpha_bars = torch.cumprod(alphas, dim=0)
        posterior = torch.zeros_like(betas)
        posterior[1:] = (1.0 - alpha_bars[:-1]) / (1.0 - alpha_bars[1:]) * betas[1:]
        for name, value in (("betas", betas), ("alphas", alphas), ("alpha_bars", alpha_bars),
                            ("posterior_variance", posterior)):
            self.register_buffer(name, value.float(), persistent=False)

    @property
    def num_steps(self) -> int:
        return self.config.num_steps

    def sample_timesteps(self, batch: int, generator: torch.Generator) -> torch.Tensor:
        """(batch,) int64 timesteps uniform in 1..T, drawn from ``generator`` (required; any device)."""
        generator = require_generator(generator, "VarianceSchedule.sample_timesteps")
        return torch.randint(1, self.num_steps + 1, (batch,), generator=generator,
                             device=generator.device).to(self.betas.device)

    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """x_t = sqrt(alpha_bar_t) x_0 + sqrt(1 - alpha_bar_t) eps, for (B, N, 3) x0 and (B,) t."""
        ab = self.alpha_bars[t].view(-1, *([1] * (x0.dim() - 1)))
        return ab.sqrt() * x0 + (1.0 - ab).sqrt() * noise
