"""The SE(3) block's two invariant layers: radial-kernel point convolution and the 3D
scale-invariant graph convolution (paper Sec. 3.2, Eq. 6-10, Fig. 3c-d).

Both work on a ball neighbourhood N_x of radius r around each centre x, given as gathered
neighbour coordinates (B, M, k, 3), features (B, M, k, C) and a (B, M, k) validity mask.

Radial kernels (``radial_kernels``): the initial kernel points are the K - 1 neighbours closest
to the centre in *feature* space; each is projected along its radius onto the ball's surface,
x~_k = x + r (x_k - x) / |x_k - x|, and one kernel point is fixed at the centre. The kernel thus
adapts to the domain (observed points, seed points or both) and rotates with the input, so the
layers built on it are invariant to rotations and translations of the input (distances and
inner products of co-rotating vectors only). Rotating these data-dependent kernels once more by
each group element would permute a group axis by conjugation rather than by left translation
(see ``group_layers``); the group branch therefore uses the fixed icosahedral kernel, and these
layers give the block its invariant features.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import nn

_EPS = 1e-9
_FAR = 1e10


@dataclasses.dataclass
class RadialKernels:
    """Radial kernels of M balls (K - 1 radial points plus the fixed centre).

    offsets: (B, M, K, 3) kernel points relative to the centre (row 0 is the centre, zeros).
    directions: (B, M, K - 1, 3) unit radial directions of the radial points.
    source_xyz: (B, M, K - 1, 3) the initial kernel points x_k (absolute coordinates).
    features: (B, M, K - 1, C) their features h_j^k.
    mask: (B, M, K - 1) which radial points exist (a ball may hold fewer than K - 1 neighbours).
    """

    offsets: torch.Tensor
    directions: torch.Tensor
    source_xyz: torch.Tensor
    features: torch.Tensor
    mask: torch.Tensor


def radial_kernels(centres: torch.Tensor, centre_features: torch.Tensor, neighbour_xyz: torch.Tensor,
                   neighbour_features: torch.Tensor, neighbour_mask: torch.Tensor, kernel_points: int,
                   radius: float) -> RadialKernels:
    """Pick each ball's K - 1 feature-nearest neighbours and project them onto the sphere.

    Args:
        centres: (B, M, 3); centre_features (B, M, C); neighbour_xyz (B, M, k, 3);
        neighbour_features (B, M, k, C); neighbour_mask (B, M, k) bool.
        kernel_points: K, the centre included. radius: r, in the coordinates' units.
    """
    rel = neighbour_xyz - centres.unsqueeze(2)
    dist = rel.norm(dim=-1)
    # A neighbour on the centre has no radial direction: it is the fixed centre kernel point already.
    usable = neighbour_mask & (dist > 1e-6 * radius)
    fdist = (neighbour_features - centre_features.unsqueeze(2)).norm(dim=-1).masked_fill(~usable, _FAR)
    count = min(kernel_points - 1, neighbour_xyz.shape[2])
    order = torch.topk(fdist, count, dim=-1, largest=False).indices  # (B, M, K - 1)
    mask = torch.gather(usable, 2, order)
    pick = lambda t: torch.gather(t, 2, order[..., None].expand(-1, -1, -1, t.shape[-1]))  # noqa: E731
    directions = pick(rel) / pick(dist[..., None]).clamp_min(_EPS)
    directions = directions * mask[..., None]
    offsets = torch.cat([torch.zeros_like(directions[:, :, :1]), radius * directions], dim=2)
    return RadialKernels(offsets=offsets, directions=directions, source_xyz=pick(neighbour_xyz),
                         features=pick(neighbour_features), mask=mask)


class RadialKernelPointConv(nn.Module):
    """KPConv's linear correlation over radial kernels (Eq. 6-7).

    out(x) = (1 / |N_x|) sum_{x_i in N_x} sum_k relu(1 - |x_i - x - x~_k| / sigma) W_k f_i

    KPConv sums over the ball; we divide by the number of valid neighbours so that magnitudes
    do not depend on the density, which halves from stage to stage. sigma = 0.6 r: a neighbour
    feeds every kernel point within 0.6 r of it (the centre point, if it lies that close; the
    radial points near its direction otherwise). A neighbour far from all the data-chosen
    kernel points (which can cluster on one side of the ball) contributes nothing.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_points: int, radius: float):
        super().__init__()
        self.radius = radius
        self.sigma = 0.6 * radius
        self.weight = nn.Parameter(torch.randn(kernel_points, in_channels, out_channels)
                                   / math.sqrt(kernel_points * in_channels))
        self.bias = nn.Parameter(torch.zeros(out_channels))

    def forward(self, centres: torch.Tensor, neighbour_xyz: torch.Tensor, neighbour_features: torch.Tensor,
                neighbour_mask: torch.Tensor, kernels: RadialKernels) -> torch.Tensor:
        """(B, M, 3), (B, M, k, 3), (B, M, k, C), (B, M, k), kernels -> (B, M, C_out)."""
        rel = neighbour_xyz - centres.unsqueeze(2)  # (B, M, k, 3)
        sq = (rel.pow(2).sum(-1, keepdim=True) + kernels.offsets.pow(2).sum(-1).unsqueeze(2)
              - 2.0 * torch.einsum("bmni,bmki->bmnk", rel, kernels.offsets))
        d = (sq.clamp_min(0.0) + 1e-12).sqrt()  # (B, M, k, K); matmul form and gradient guard as in group_layers
        kernel_valid = torch.cat([torch.ones_like(kernels.mask[..., :1]), kernels.mask], dim=-1)
        corr = torch.relu(1.0 - d / self.sigma) * neighbour_mask[..., None] * kernel_valid[:, :, None, :]
        k = kernel_valid.shape[-1]
        pooled = torch.einsum("bmnk,bmnc->bmkc", corr, neighbour_features)  # (B, M, K, C)
        out = torch.einsum("bmkc,kco->bmo", pooled, self.weight[:k])
        count = neighbour_mask.sum(-1, keepdim=True).clamp_min(1)
        return out / count + self.bias


def _mlp(channels: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(channels) - 1):
        layers.append(nn.Linear(channels[i], channels[i + 1]))
        if i < len(channels) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class ScaleInvariantGraphConv(nn.Module):
    """The 3D scale-invariant graph convolution over the graph {centre} + radial kernel points.

    Node embeddings of the radial points are their initial kernels' features mapped along the
    unit radial direction, h_j = linear(h_j^k (x) r_j) (Eq. 9): a (C', 3) vector feature per node.
    The edge MLP phi_e sees the centre's features, h_j^k, the inner products of h_j with the
    ball's mean vector feature and the edge attribute alpha_ij = r_j . r_mean (the angular layout
    of the kernel); the node MLP phi_h combines the centre, the messages (averaged over the
    valid radial points, Eq. 10 sums them) and the lengths of the mean vector features.
    Only unit directions and inner products enter, so the output does not change when the input
    coordinates are scaled (or rotated, or translated).

    The paper writes r_j = (x_k - x~_k) / |x_k - x~_k|, which is the same radial line but flips
    sign with the side of the sphere and is undefined for a point on it; we use the outward
    direction (x_k - x) / |x_k - x|.
    """

    def __init__(self, in_channels: int, out_channels: int, vector_channels: int | None = None):
        super().__init__()
        v = vector_channels or in_channels
        self.to_vector = nn.Linear(in_channels, v, bias=False)  # no bias: it must act on h (x) r only
        self.edge = _mlp([2 * in_channels + v + 1, out_channels, out_channels])
        self.node = _mlp([in_channels + out_channels + v, out_channels, out_channels])

    def forward(self, centres: torch.Tensor, centre_features: torch.Tensor, kernels: RadialKernels) -> torch.Tensor:
        """(B, M, 3) centres, (B, M, C) centre features and the balls' radial kernels -> (B, M, C_out)."""
        # Directions from the kernel's source points, so the layer can be checked on its own coordinates.
        rel = kernels.source_xyz - centres.unsqueeze(2)
        mask = kernels.mask.to(rel.dtype)[..., None]
        r = rel / rel.norm(dim=-1, keepdim=True).clamp_min(_EPS) * mask  # (B, M, K-1, 3)
        # Vector node features h_j = a_j (x) r_j with a_j = linear(h_j^k) (B, M, K-1, V), and their
        # mean m = (1/n) sum_l a_l (x) r_l. Their inner products only need the Gram matrix of the
        # directions: <h_j, m>_v = a_jv (1/n) sum_l a_lv (r_j . r_l), so no (..., V, 3) tensor is built.
        a = self.to_vector(kernels.features)
        count = mask.sum(2).clamp_min(1.0)  # (B, M, 1)
        gram = torch.einsum("bmji,bmli->bmjl", r, r)  # (B, M, K-1, K-1)
        mixed = torch.einsum("bmjl,bmlv->bmjv", gram, a) / count[..., None]  # (1/n) sum_l G_jl a_l
        projections = a * mixed  # (B, M, K-1, V) = <h_j, m>
        lengths = (projections.sum(2) / count).clamp_min(0.0).add(1e-12).sqrt()  # |m|_v
        alpha = gram.sum(-1, keepdim=True)  # r_j . sum_l r_l (B, M, K-1, 1)
        alpha = alpha / (gram.sum((-1, -2))[..., None, None].clamp_min(0.0).add(1e-12).sqrt())  # r_j . r_mean
        centre = centre_features.unsqueeze(2).expand(-1, -1, r.shape[2], -1)
        messages = self.edge(torch.cat([centre, kernels.features, projections, alpha], dim=-1)) * mask
        aggregated = messages.sum(2) / count
        return self.node(torch.cat([centre_features, aggregated, lengths], dim=-1))
