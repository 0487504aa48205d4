"""Which observed points a pyramid stage keeps: Shape-Guided Sampling (SGS) and its alternatives.

SGS (paper Eq. 2-4) keeps half of the points by *spatial feature distance* — nu_i, the sum over
prior points of ||f_i - f_j^(r)||, smallest first — and the other half by *semantic similarity* —
the attention that the prior's features, as queries, pay to each observed point (softmax over the
observed points of f_r . f_i / sqrt(d), summed over the prior's queries), largest first among the
points not taken yet. The second criterion keeps the samples from piling up on one region.
The sqrt(d) temperature is ours (the paper's score has none); it keeps the softmax from
saturating at d = 32 or more without changing each query's ranking.

Alternatives for the ablation: ``fps`` (farthest-point, deterministic), ``random`` (uniform
without replacement, from the torch.Generator passed in), ``uniform`` (evenly spaced in stored order).
All modes prefer valid points; an instance with fewer valid points than requested gets padding
(or repeats, for fps and uniform); ``kept_mask`` says which samples are real, counting a
repeated point once.
"""

from __future__ import annotations

import math

import torch

from selfsrpe.model.point_ops import farthest_point_sample, gather_points
from selfsrpe.randomness import require_generator

_INF = float("inf")


def shape_guided_sample(features: torch.Tensor, mask: torch.Tensor, prior_features: torch.Tensor,
                        count: int) -> torch.Tensor:
    """(B, count) indices by SGS from (B, N, C) observed features, (B, N) mask, (B, Nr, C) prior features."""
    by_distance = count // 2
    nu = torch.cdist(features, prior_features).sum(-1).masked_fill(~mask, _INF)  # (B, N)
    first = torch.topk(nu, by_distance, dim=1, largest=False).indices
    scores = torch.einsum("brc,bnc->brn", prior_features, features) / math.sqrt(features.shape[-1])
    scores = scores.masked_fill(~mask[:, None, :], -_INF)
    alpha = torch.softmax(scores, dim=-1).nan_to_num(0.0).sum(1)  # (B, N) attention received
    alpha = alpha.masked_fill(~mask, -1.0)  # below every valid point, above the points already taken
    alpha = alpha.scatter(1, first, -2.0)
    second = torch.topk(alpha, count - by_distance, dim=1).indices
    return torch.cat([first, second], dim=1)


def uniform_sample(mask: torch.Tensor, count: int) -> torch.Tensor:
    """(B, count) evenly spaced valid points in stored order (repeats if fewer than ``count``)."""
    order = torch.sort((~mask).to(torch.int8), dim=1, stable=True).indices  # valid points first, in order
    valid = mask.sum(1, keepdim=True).clamp_min(1)
    slots = torch.arange(count, device=mask.device)[None]
    return torch.gather(order, 1, (slots * valid) // count)


def random_sample(mask: torch.Tensor, count: int, generator: torch.Generator) -> torch.Tensor:
    """(B, count) random valid points without replacement (padding last), drawn from ``generator``
    (required: the ``random`` ablation never falls back to torch's global generator)."""
    generator = require_generator(generator, 'sampling mode "random"')
    keys = torch.rand(mask.shape, generator=generator, device=generator.device).to(mask.device).masked_fill(~mask, -1.0)
    return torch.topk(keys, count, dim=1).indices


def sample_points(mode: str, xyz: torch.Tensor, features: torch.Tensor, mask: torch.Tensor,
                  prior_features: torch.Tensor, count: int, generator: torch.Generator | None = None
                  ) -> torch.Tensor:
    """(B, count) indices of the points a stage keeps, by ``mode`` (see the module docstring).

    ``generator`` is needed by ``random`` only (an error there when it is None); the others are
    deterministic.
    """
    if mode == "shape_guided":
        return shape_guided_sample(features, mask, prior_features, count)
    if mode == "fps":
        return farthest_point_sample(xyz, count, mask)
    if mode == "random":
        return random_sample(mask, count, generator)
    if mode == "uniform":
        return uniform_sample(mask, count)
    raise ValueError(f"unknown sampling mode {mode!r}; accepted: shape_guided, fps, random, uniform")


def kept_mask(mask: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """(B, count) bool: the sample is a valid point and its first occurrence in the row."""
    order = torch.sort(index, dim=1, stable=True)
    repeated = torch.zeros_like(index, dtype=torch.bool)
    repeated[:, 1:] = order.values[:, 1:] == order.values[:, :-1]
    first = torch.ones_like(repeated).scatter(1, order.indices, ~repeated)
    return gather_points(mask, index) & first
