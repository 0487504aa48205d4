"""Point-cloud operations in pure PyTorch (run on the CPU; no CUDA-only kernels).

Shapes: batches of B instances with N points, ``xyz`` (B, N, 3); optional ``mask`` (B, N) bool
marks valid points, so instances with different point counts share one padded batch. Every
operation is vectorised over the batch and the points; farthest-point sampling iterates over
the samples it picks (inherently sequential), not over points.
"""

from __future__ import annotations

import torch

_FAR = 1e10


def gather_points(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """Pick rows of (B, N, *C) ``values`` with (B, *S) ``index`` -> (B, *S, *C)."""
    b = values.shape[0]
    flat = index.reshape(b, -1)
    trailing = values.shape[2:]
    picked = torch.gather(values, 1, flat.view(b, -1, *([1] * len(trailing))).expand(-1, -1, *trailing))
    return picked.view(*index.shape, *trailing)


def pairwise_sq_dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(B, N, M) squared distances between (B, N, 3) and (B, M, 3).

    Matmul form |a|^2 + |b|^2 - 2 a.b (several times faster on the CPU than broadcasting the
    differences); clamped at 0 against round-off.
    """
    sq = a.pow(2).sum(-1, keepdim=True) + b.pow(2).sum(-1).unsqueeze(1) - 2.0 * torch.bmm(a, b.transpose(1, 2))
    return sq.clamp_min(0.0)


def farthest_point_sample(xyz: torch.Tensor, count: int, mask: torch.Tensor | None = None) -> torch.Tensor:
    """(B, count) indices of a farthest-point subset, deterministic: starts at the first valid point.

    Invalid points (mask False) are never picked unless an instance has fewer valid points than
    ``count``, in which case its valid points repeat.
    """
    b, n, _ = xyz.shape
    valid = torch.ones(b, n, dtype=torch.bool, device=xyz.device) if mask is None else mask
    chosen = torch.empty(b, count, dtype=torch.long, device=xyz.device)
    dist = torch.where(valid, torch.full((b, n), _FAR, device=xyz.device), torch.full((b, n), -1.0, device=xyz.device))
    current = valid.float().argmax(dim=1)  # first valid point
    for i in range(count):
        chosen[:, i] = current
        d = (xyz - gather_points(xyz, current[:, None])).pow(2).sum(-1)
        dist = torch.where(valid, torch.minimum(dist, d), dist)
        current = dist.argmax(dim=1)
    return chosen


def knn(query: torch.Tensor, reference: torch.Tensor, k: int, reference_mask: torch.Tensor | None = None
        ) -> tuple[torch.Tensor, torch.Tensor]:
    """k nearest reference points of each query point: (B, Q, k) indices and squared distances.

    The order comes from distances computed pair by pair (``torch.cdist`` without the matmul
    form, no gradient), sorted stably: equal distances go to the lower reference index. Exact
    ties are common (seed points that collapse onto the same observed point), and the matmul
    form gives identical reference points distances that differ by round-off depending on their
    position, which ``torch.topk`` then ordered differently for a rotated or moved input on one
    machine (the encoder's equivariance tests). The distances returned are the matmul form's
    (``pairwise_sq_dist``), as before, so gradients are unchanged.
    """
    d = pairwise_sq_dist(query, reference)
    with torch.no_grad():
        exact = torch.cdist(query, reference, compute_mode="donot_use_mm_for_euclid_dist")
        if reference_mask is not None:
            exact = exact.masked_fill(~reference_mask[:, None, :], _FAR)
        idx = torch.sort(exact, dim=-1, stable=True).indices[..., :k]
    if reference_mask is not None:
        d = d.masked_fill(~reference_mask[:, None, :], _FAR)
    return idx, torch.gather(d, -1, idx)


def ball_query(query: torch.Tensor, reference: torch.Tensor, radius: float, k: int,
               reference_mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Up to k reference points within ``radius`` of each query point, nearest first.

    Returns (B, Q, k) indices and a (B, Q, k) bool mask of which slots hold a real neighbour
    (slots past the last neighbour repeat the nearest one and are masked out).
    """
    idx, dist = knn(query, reference, k, reference_mask)
    inside = dist <= radius * radius
    inside[..., 0] |= dist[..., 0] < _FAR  # the nearest point always counts: no empty ball
    idx = torch.where(inside, idx, idx[..., :1].expand_as(idx))
    return idx, inside


def interpolate(coarse_xyz: torch.Tensor, coarse_values: torch.Tensor, fine_xyz: torch.Tensor, neighbours: int = 3
                ) -> torch.Tensor:
    """Inverse-distance interpolation of (B, N_coarse, *C) values at (B, N_fine, 3) points from their
    ``neighbours`` nearest coarse points: -> (B, N_fine, *C)."""
    idx, sq = knn(fine_xyz, coarse_xyz, min(neighbours, coarse_xyz.shape[1]))
    w = 1.0 / (sq + 1e-8)
    w = w / w.sum(-1, keepdim=True)
    return (gather_points(coarse_values, idx) * w.view(*w.shape, *([1] * (coarse_values.dim() - 2)))).sum(2)
