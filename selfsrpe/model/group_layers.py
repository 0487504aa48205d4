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
        # The icosahedron's vertex set is invariant under its own group: R_g k_p = k_{pi_g(p)}. So
        # the 60 rotated kernels are 60 relabellings of the same 13 points, and the correlations
        # need computing for 13 kernel points only (not 780).
        rotated = torch.einsum("gij,pj->gpi", rotations, kernel)
        gap, image = torch.cdist(rotated, kernel.expand(len(rotations), -1, -1)).min(dim=-1)  # (G, P)
        if gap.max() > 1e-9 * radius:
            raise AssertionError("icosahedral kernel is not closed under the group")
        # Weight of kernel point q under element g: W[pi_g^-1(q)].
        self.register_buffer("kernel", kernel, persistent=False)  # float64, cast per call
        self.register_buffer("inverse_image", torch.argsort(image, dim=1), persistent=False)  # (G, P)
        # The same relabelling as a (G, P, P) one-hot matrix: gathering the weight stacks by a matmul
        # with it copies them exactly, and its backward is a matmul too, whose sums over g do not
        # depend on thread scheduling (the backward of ``weight[inverse_image]`` is an accumulating
        # index_put, which on several CPU threads adds in varying order: runs with the same seed
        # then differed in the last bits).
        self.register_buffer("inverse_one_hot", nn.functional.one_hot(self.inverse_image, len(kernel)).to(torch.float64),
                             persistent=False)
        self.sigma = sigma if sigma is not None else radius / 2.0
        self.weight = nn.Parameter(torch.randn(len(kernel), in_channels, out_channels) / math.sqrt(len(kernel) * in_channels))
        self.bias = nn.Parameter(torch.zeros(out_channels))

    def forward(self, xyz: torch.Tensor, features: torch.Tensor, centres: torch.Tensor, neighbours: torch.Tensor,
                neighbour_mask: torch.Tensor | None = None) -> torch.Tensor:
        """(B, N, 3) points, (B, N, C) invariant features, (B, M, 3) centres and (B, M, k) neighbour
        indices (and mask) -> (B, M, C_out, G) group features.

        out[g] = sum_i sum_p corr(x_i, R_g k_p) W_p f_i = sum_q A_q W_{pi_g^-1(q)} with
        A_q = sum_i corr(x_i, k_q) f_i: one small correlation, then one matmul with the 60
        relabelled weight stacks.
        """
        rel = gather_points(xyz, neighbours) - centres.unsqueeze(2)  # (B, M, k, 3)
        kernel = self.kernel.to(rel.dtype)
        # |a - b|^2 = |a|^2 + |b|^2 - 2 a.b; the clamp absorbs round-off, +1e-12 keeps the gradient finite at 0.
        sq = rel.pow(2).sum(-1, keepdim=True) + kernel.pow(2).sum(-1) - 2.0 * rel @ kernel.T  # (B, M, k, P)
        corr = torch.relu(1.0 - (sq.clamp_min(0.0) + 1e-12).sqrt() / self.sigma)
        if neighbour_mask is not None:
            corr = corr * neighbour_mask[..., None]
        pooled = torch.einsum("bmkq,bmkc->bmqc", corr, gather_points(features, neighbours))  # (B, M, P, C)
        b, m, p, c = pooled.shape
        g, o = self.inverse_image.shape[0], self.weight.shape[2]
        # (G, P, C, O): [g, q] = W[pi_g^-1(q)]
        stacked = torch.einsum("gqp,pco->gqco", self.inverse_one_hot.to(self.weight.dtype), self.weight)
        out = pooled.reshape(b * m, p * c) @ stacked.permute(1, 2, 0, 3).reshape(p * c, g * o)
        return out.view(b, m, g, o).transpose(2, 3) + self.bias[:, None]


class _SlotGatherSum(torch.autograd.Function):
    """out[..., g, :] = sum_m z[..., rows[g * M + m], :] for a bijective ``rows`` over G x M rows.

    Each row of z feeds exactly one output element (``sources[r]``), so the gradient is a plain
    gather of the output gradient: no zero-filled buffer, no index_add, no materialised expand.
    """

    @staticmethod
    def forward(ctx, z: torch.Tensor, rows: torch.Tensor, sources: torch.Tensor, slots: int) -> torch.Tensor:
        ctx.save_for_backward(sources)
        b, n, gm, o = z.shape
        return z.index_select(2, rows).view(b, n, gm // slots, slots, o).sum(3)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        (sources,) = ctx.saved_tensors
        return grad.index_select(2, sources), None, None, None


class GroupConv(nn.Module):
    """Convolution along the group axis over each element and its k neighbours."""

    def __init__(self, in_channels: int, out_channels: int, neighbours: int = 12):
        super().__init__()
        group = icosahedral_group(neighbours)
        slots = np.concatenate([np.arange(group.order)[:, None], group.neighbours], axis=1)  # (G, k + 1)
        self.register_buffer("slots", torch.as_tensor(slots, dtype=torch.long), persistent=False)
        # Row (slots[g, m], m) of the projections for output (g, m). For each slot m, g -> g n_m is a
        # bijection of the group, so this gather is a permutation of all G x (k + 1) rows.
        rows = (slots * slots.shape[1] + np.arange(slots.shape[1])).flatten()
        assert np.array_equal(np.sort(rows), np.arange(rows.size)), "group-convolution slots must be bijective"
        self.register_buffer("rows", torch.as_tensor(rows, dtype=torch.long), persistent=False)
        # sources[r]: the output element that row r of the projections feeds.
        sources = np.argsort(rows) // slots.shape[1]
        self.register_buffer("sources", torch.as_tensor(sources, dtype=torch.long), persistent=False)
        self.weight = nn.Parameter(torch.randn(slots.shape[1], in_channels, out_channels) / math.sqrt(slots.shape[1] * in_channels))
        self.bias = nn.Parameter(torch.zeros(out_channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, N, C, G) -> (B, N, C_out, G).

        out[..., o, g] = sum_m sum_c W[m, c, o] x[..., c, slots[g, m]], computed as one matmul to
        all (slot, output) pairs, then a gather of rows (slots[g, m], m) summed over m. The
        gather is a permutation of the rows, so its backward is a gather too (``_SlotGatherSum``)
        instead of a zero-filled index_add.
        """
        b, n, c, g = x.shape
        m, _, o = self.weight.shape
        z = torch.matmul(x.transpose(2, 3), self.weight.permute(1, 0, 2).reshape(c, m * o))  # (B, N, G, M * O)
        picked = _SlotGatherSum.apply(z.reshape(b, n, g * m, o), self.rows, self.sources, m)  # (B, N, G, O)
        return picked.transpose(2, 3) + self.bias[:, None]
