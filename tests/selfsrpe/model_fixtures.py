"""Tiny network configurations and inputs shared by the model tests (sizes for speed, not accuracy)."""

from __future__ import annotations

import dataclasses

import torch

from selfsrpe.model.config import AblationConfig, DenoiserConfig, EncoderConfig, ModelConfig
from selfsrpe.data.batching import InstanceBatch

TINY = ModelConfig(
    observed_points=64, prior_points=32, shape_points=32, fast_steps=3, selection_points=16,
    encoder=EncoderConfig(channels=8, radii=(0.6, 0.8, 1.1, 1.5), neighbours=8, kernel_points=5, seed_neighbours=4,
                          embedding_neighbours=6, attention_heads=2, latent_channels=8, head_channels=8),
    denoiser=DenoiserConfig(channels=8, radii=(0.5, 0.7, 0.9, 1.2), neighbours=6, kernel_points=4, time_channels=8),
)


def tiny(**ablation) -> ModelConfig:
    return dataclasses.replace(TINY, ablation=AblationConfig(**ablation))


def random_batch(dtype=torch.float64, k: int = 2, n: int = 64, nr: int = 32, seed: int = 0,
                 valid: list[int] | None = None) -> InstanceBatch:
    """Anisotropic random clouds ~0.6 m in front of the camera, random unit normals, random priors."""
    g = torch.Generator().manual_seed(seed)
    points = (torch.rand(k, n, 3, generator=g, dtype=dtype) - 0.5) * torch.tensor([0.2, 0.12, 0.07], dtype=dtype)
    points = points + torch.tensor([0.05, -0.02, 0.6], dtype=dtype)
    normals = torch.nn.functional.normalize(torch.randn(k, n, 3, generator=g, dtype=dtype), dim=-1)
    mask = torch.ones(k, n, dtype=torch.bool)
    for i, count in enumerate(valid or []):
        mask[i, count:] = False
    priors = torch.rand(k, nr, 3, generator=g, dtype=dtype) - 0.5
    return InstanceBatch(points, normals, mask, priors)
