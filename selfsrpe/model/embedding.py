"""PointNet-style embeddings F_0 of the observed cloud and F_r of the category prior.

The observed embedding sees only rotation-, translation- and scale-invariant descriptors of a
normalised cloud (centred on its centroid, divided by its RMS radius): per point its radius and
the cosine between its normal and its radial direction, and per kNN pair the point-pair feature
(distance, the two normal-to-offset cosines, the normal-to-normal cosine). That keeps F_0 exactly
invariant, which the pyramid needs so that rotating the input by a group element only permutes
the group axis of its group features. The prior lives in its fixed canonical frame, so its
embedding may (and does) look at raw NOCS coordinates.
"""

from __future__ import annotations

import torch
from torch import nn

from selfsrpe.model.point_ops import gather_points, knn

_EPS = 1e-9
_NEG = -1e9


def shared_mlp(channels: list[int], final_activation: bool = True) -> nn.Sequential:
    """Per-point MLP over the last axis: Linear + ReLU, optionally without the last ReLU."""
    layers: list[nn.Module] = []
    for i in range(len(channels) - 1):
        layers.append(nn.Linear(channels[i], channels[i + 1]))
        if final_activation or i < len(channels) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def masked_max(x: torch.Tensor, mask: torch.Tensor, dim: int) -> torch.Tensor:
    """Max over ``dim`` of (..., N, ..., C) ``x`` ignoring entries where the broadcastable ``mask`` is False."""
    return x.masked_fill(~mask, _NEG).max(dim=dim).values


def _unit(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True).clamp_min(_EPS)


class ObservationEmbedding(nn.Module):
    """F_0: (B, N, 3) normalised points, (B, N, 3) unit normals, (B, N) mask [, (B, N, E) colours] -> (B, N, C).

    Colours (any per-point attribute that does not change with the pose) join each point's
    descriptor when ``colour_channels`` > 0.
    """

    def __init__(self, channels: int, neighbours: int, colour_channels: int = 0):
        super().__init__()
        self.neighbours, self.colour_channels = neighbours, colour_channels
        self.local = shared_mlp([6 + colour_channels, channels, channels])
        self.fuse = shared_mlp([2 * channels, channels])

    def forward(self, xyz: torch.Tensor, normals: torch.Tensor, mask: torch.Tensor,
                colours: torch.Tensor | None = None) -> torch.Tensor:
        if (colours is None) != (self.colour_channels == 0) or (
                colours is not None and colours.shape[-1] != self.colour_channels):
            got = "none" if colours is None else colours.shape[-1]
            raise ValueError(f"the embedding expects {self.colour_channels} colour channels, got {got} "
                             "(set encoder.colour_channels to match the data)")
        k = min(self.neighbours, xyz.shape[1])
        idx, _ = knn(xyz, xyz, k, mask)
        nb_mask = gather_points(mask, idx)
        offset = gather_points(xyz, idx) - xyz.unsqueeze(2)  # (B, N, k, 3)
        distance = offset.norm(dim=-1, keepdim=True)
        direction = offset / distance.clamp_min(_EPS)
        n_p = normals.unsqueeze(2)
        n_q = gather_points(normals, idx)
        pair = torch.cat([distance, (n_p * direction).sum(-1, keepdim=True), (n_q * direction).sum(-1, keepdim=True),
                          (n_p * n_q).sum(-1, keepdim=True)], dim=-1)
        radius = xyz.norm(dim=-1, keepdim=True)
        point = torch.cat([radius, (normals * _unit(xyz)).sum(-1, keepdim=True)]
                          + ([] if colours is None else [colours.to(xyz.dtype)]), dim=-1)
        descriptor = torch.cat([pair, point.unsqueeze(2).expand(-1, -1, k, -1)], dim=-1)
        local = masked_max(self.local(descriptor), nb_mask[..., None], dim=2)  # (B, N, C)
        global_ = masked_max(local, mask[..., None], dim=1)
        return self.fuse(torch.cat([local, global_.unsqueeze(1).expand_as(local)], dim=-1))


class PriorEmbedding(nn.Module):
    """F_r: (B, Nr, 3) prior points in the NOCS frame -> (B, Nr, C)."""

    def __init__(self, channels: int, neighbours: int):
        super().__init__()
        self.neighbours = neighbours
        self.local = shared_mlp([7, channels, channels])
        self.fuse = shared_mlp([2 * channels, channels])

    def forward(self, xyz: torch.Tensor) -> torch.Tensor:
        k = min(self.neighbours, xyz.shape[1])
        idx, _ = knn(xyz, xyz, k)
        offset = gather_points(xyz, idx) - xyz.unsqueeze(2)
        descriptor = torch.cat([xyz.unsqueeze(2).expand(-1, -1, k, -1), offset, offset.norm(dim=-1, keepdim=True)], -1)
        local = self.local(descriptor).max(dim=2).values
        global_ = local.max(dim=1, keepdim=True).values
        return self.fuse(torch.cat([local, global_.expand_as(local)], dim=-1))
