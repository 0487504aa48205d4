"""SE(3)-equivariant layers over the icosahedral group (EPN-style), exactly equivariant.

Group feature maps have shape (B, N, C, G) with G = 60 elements in the order of
``selfsrpe.geometry.rotation_group``. Rotating the input points by a group element h permutes
the group axis by left translation, ``F'[..., g] = F[..., index(h^-1 g)]``
(``left_translation_permutation``), which is what a per-element pose hypothesis needs; features
are unchanged by translations of the input.

- ``GroupLiftingPointConv``: points + invariant features -> group features. A KPConv linear
  correlation with fixed kernel points (the centre and the 12 icosahedron vertices on a sphere of
  radius r), the kernel rotated by every group element.
- ``GroupConv``: group features -> group features, aggregating each element with its k group
  neighbours (right translates ``g n_m``, one weight per neighbour slot, as in EPN).

Kernel points that come from the data (the paper's radial kernels from feature-space kNN) rotate
with the input; rotating those again by g would permute the group axis by conjugation, not by
left translation, so the group branch keeps a fixed kernel and data-dependent kernels belong to
the invariant branches.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from selfsrpe.geometry.rotation_group import icosahedral_group
from selfsrpe.model.point_ops import gather_points

_PHI = (1.0 + 5.0**0.5) / 2.0


def icosahedron_kernel_points(radius: float) -> torch.Tensor:
    """(13, 3) float64 kernel points: the centre and the 12 icosahedron vertices at ``radius``."""
    v = []
    for a in (-1.0, 1.0):
        for b in (-_PHI, _PHI):
            v += [(0.0, a, b), (a, b, 0.0), (b, 0.0, a)]
    v = np.asarray(v) / math.sqrt(1 + _PHI**2) * radius
    return torch.as_tensor(np.vstack([np.zeros((1, 3)), v]), dtype=torch.float64)


def left_translation_permutation(h: int) -> torch.Tensor:
    """(G,) index such that ``F_rotated[..., g] = F[..., perm[g]]`` for an input rotated by R_h."""
    group = icosahedral_group()
    return torch.as_tensor(group.table[group.inverse[h]].copy(), dtype=torch.long)


class GroupLiftingPointConv(nn.Module):
    """Point convolution whose kernel is rotated by each of the 60 group elements.

    out[b, m, :, g] = sum_{i in N(m)} sum_p relu(1 - |x_i - c_m - R_g k_p| / sigma) * W_p f_i
    """

    def __init__(self, in_channels: int, out_channels: int, radius: float, sigma: float | None = None):
        super().__init__()
        kernel = icosahedron_kernel_points(radius)
        rotations = torch.as_tensor(np.array(icosahedral_group().rotations), dtype=torch.float64)
        # Built in float64 and cast per call: the rotated kernel set is exact to the input's precision.
        self.register_buffer("rotated_kernels", torch.einsum("gij,pj->gpi", rotations, kernel), persistent=False)
        self.sigma = sigma if sigma is not None else radius / 2.0
        self.weight = nn.Parameter(torch.randn(len(kernel), in_channels, out_channels) / math.sqrt(len(kernel) * in_channels))
        self.bias = nn.Parameter(torch.zeros(out_channels))

    def forward(self, xyz: torch.Tensor, features: torch.Tensor, centres: torch.Tensor, neighbours: torch.Tensor,
                neighbour_mask: torch.Tensor | None = None) -> torch.Tensor:
        """(B, N, 3) points, (B, N, C) invariant features, (B, M, 3) centres and (B, M, k) neighbour
        indices (and mask) -> (B, M, C_out, G) group features."""
        rel = gather_points(xyz, neighbours) - centres.unsqueeze(2)  # (B, M, k, 3)
        kernels = self.rotated_kernels.to(rel.dtype)
        # |a - b|^2 = |a|^2 + |b|^2 - 2 a.b: one matmul instead of a norm over a (B, M, k, G, P, 3)
        # tensor (30x faster on the CPU); the clamp absorbs the tiny negative round-off.
        sq = (rel.pow(2).sum(-1)[..., None, None] + kernels.pow(2).sum(-1)
              - 2.0 * torch.einsum("bmki,gpi->bmkgp", rel, kernels))
        d = (sq.clamp_min(0.0) + 1e-12).sqrt()  # (B, M, k, G, P); +1e-12: finite gradient at d = 0
        corr = torch.relu(1.0 - d / self.sigma)
        if neighbour_mask is not None:
            corr = corr * neighbour_mask[..., None, None]
        projected = torch.einsum("bmkc,pco->bmkpo", gather_points(features, neighbours), self.weight)
        return torch.einsum("bmkgp,bmkpo->bmog", corr, projected) + self.bias[:, None]


class GroupConv(nn.Module):
    """Convolution along the group axis over each element and its k neighbours."""

    def __init__(self, in_channels: int, out_channels: int, neighbours: int = 12):
        super().__init__()
        group = icosahedral_group(neighbours)
        slots = np.concatenate([np.arange(group.order)[:, None], group.neighbours], axis=1)  # (G, k + 1)
        self.register_buffer("slots", torch.as_tensor(slots, dtype=torch.long), persistent=False)
        rows = slots * slots.shape[1] + np.arange(slots.shape[1])  # row (slots[g, m], m) of the projections
        self.register_buffer("rows", torch.as_tensor(rows.flatten(), dtype=torch.long), persistent=False)
        self.weight = nn.Parameter(torch.randn(slots.shape[1], in_channels, out_channels) / math.sqrt(slots.shape[1] * in_channels))
        self.bias = nn.Parameter(torch.zeros(out_channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, N, C, G) -> (B, N, C_out, G).

        out[..., o, g] = sum_m sum_c W[m, c, o] x[..., c, slots[g, m]], computed as one matmul to
        all (slot, output) pairs, then a gather of rows (slots[g, m], m): the gather runs on a
        contiguous axis, which makes its backward (an index_add) far cheaper than indexing the
        last axis of x.
        """
        b, n, c, g = x.shape
        m, _, o = self.weight.shape
        z = torch.matmul(x.transpose(2, 3), self.weight.permute(1, 0, 2).reshape(c, m * o))  # (B, N, G, M * O)
        picked = z.reshape(b, n, g * m, o).index_select(2, self.rows).view(b, n, g, m, o).sum(3)
        return picked.transpose(2, 3) + self.bias[:, None]
