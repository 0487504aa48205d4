"""Pose and scale hypothesis heads: one (R, t, s) hypothesis per icosahedral group element.

Pose convention (camera frame, metres): ``p_cam = s * R @ p_nocs + t``, s the bounding-box
diagonal. The heads consume group feature maps (B, M, C, G) (G = 60, order of
``selfsrpe.geometry.rotation_group``) and act identically on every element g, so a left
translation of the group axis (input rotated by R_h, ``perm = left_translation_permutation(h)``,
``perm[g] = index(h^-1 g)``) permutes the hypotheses and rotates them by R_h::

    R'[:, g] = R_h @ R[:, perm[g]]
    t'[:, g] - c' = R_h @ (t[:, perm[g]] - c)        (c, c' the input centroids)
    s'[:, g] = s[:, perm[g]]

because R'^(g) = R_g Q(q_{h^-1 g}) = R_h R_{h^-1 g} Q(q_{h^-1 g}) = R_h R^(perm[g]).
The hypothesis sets are consumed by ``selfsrpe.model.hypotheses.select_hypotheses``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch
from torch import nn

from selfsrpe.geometry.rotation_group import icosahedral_group
from selfsrpe.geometry.transforms import quaternion_to_matrix


def masked_max_pool(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Max over the point axis 1 of (B, M, ...) features, valid points only -> (B, ...).

    Invalid points are filled with -inf so they never win; an instance with no valid point gets
    zeros rather than -inf (keeps downstream arithmetic finite).
    """
    m = mask.reshape(mask.shape + (1,) * (x.dim() - 2))
    pooled = x.masked_fill(~m, float("-inf")).max(dim=1).values
    any_valid = mask.any(dim=1).reshape((-1,) + (1,) * (pooled.dim() - 1))
    return torch.where(any_valid, pooled, torch.zeros_like(pooled))


def _mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers with ReLU between them (none after the last), acting on the last axis."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


@dataclasses.dataclass
class PoseHypotheses:
    """Per-element pose hypotheses, camera frame.

    rotations: (B, G, 3, 3); translations: (B, G, 3) metres; pose_features: (B, hidden, G), the
    pooled per-element features (input of the scale head).
    """

    rotations: torch.Tensor
    translations: torch.Tensor
    pose_features: torch.Tensor


class PoseHypothesisHead(nn.Module):
    """Channel-wise MLP per (point, element) -> masked max-pool over points -> per-element decoder.

    All weights are shared over g, so the head commutes with permutations of the group axis.
    """

    def __init__(self, in_channels: int, hidden: int):
        super().__init__()
        rotations = torch.as_tensor(np.array(icosahedral_group().rotations), dtype=torch.float64)
        self.register_buffer("group_rotations", rotations, persistent=False)  # (G, 3, 3)
        self.encoder = _mlp([in_channels, hidden, hidden])
        self.decoder = _mlp([hidden, hidden, 7])  # 4 quaternion + 3 translation-offset numbers
        # Start every hypothesis at exactly its group element (q = identity): the 60 elements
        # already cover SO(3) uniformly, and a random initial residual would break that coverage
        # before training has decided which element fits.
        with torch.no_grad():
            self.decoder[-1].weight[:4].zero_()
            self.decoder[-1].bias[:4].copy_(torch.tensor([1.0, 0.0, 0.0, 0.0]))

    def forward(self, group_features: torch.Tensor, mask: torch.Tensor, centroid: torch.Tensor,
                extent: torch.Tensor) -> PoseHypotheses:
        """(B, M, C, G) features, (B, M) bool valid-point mask, (B, 3) centroid (m), (B,) extent (m)."""
        x = self.encoder(group_features.transpose(2, 3))  # (B, M, G, hidden), same MLP for every g
        pooled = masked_max_pool(x, mask)  # (B, G, hidden)
        out = self.decoder(pooled)  # (B, G, 7)
        R_g = self.group_rotations.to(out.dtype)
        rotations = R_g @ quaternion_to_matrix(out[..., :4])  # residual expressed in element g's frame
        # Offset in element g's frame, in units of the cloud extent: rotates (and scales) with the input.
        offsets = torch.einsum("gij,bgj->bgi", R_g, out[..., 4:])
        translations = centroid[:, None, :] + extent[:, None, None] * offsets
        return PoseHypotheses(rotations=rotations, translations=translations, pose_features=pooled.transpose(1, 2))


class ScaleHypothesisHead(nn.Module):
    """Scale hypotheses (B, G), metres: extent * softplus(decoder(base(F_4) + proj(pose_features_g)))."""

    # Assumption: ``extent`` is the RMS radius of the cloud about its centroid, and an object's
    # bounding-box diagonal is roughly twice that, so the decoder starts at softplus(.) ~= 2.
    INITIAL_RATIO = 2.0

    def __init__(self, invariant_channels: int, pose_channels: int, hidden: int):
        super().__init__()
        self.base = _mlp([invariant_channels, hidden, hidden])
        self.pose_projection = nn.Linear(pose_channels, hidden)
        self.decoder = _mlp([hidden, hidden, 1])
        with torch.no_grad():
            # Small last-layer weights + softplus^-1 bias: initial scales near INITIAL_RATIO * extent.
            self.decoder[-1].weight.mul_(0.01)
            self.decoder[-1].bias.fill_(math.log(math.expm1(self.INITIAL_RATIO)))

    def forward(self, invariant_features: torch.Tensor, mask: torch.Tensor, pose_features: torch.Tensor,
                extent: torch.Tensor) -> torch.Tensor:
        """(B, M, C) invariant F_4, (B, M) mask, (B, hidden_pose, G) pose features, (B,) extent -> (B, G)."""
        base = masked_max_pool(self.base(invariant_features), mask)  # (B, hidden), invariant
        x = base[:, None, :] + self.pose_projection(pose_features.transpose(1, 2))  # (B, G, hidden)
        return extent[:, None] * nn.functional.softplus(self.decoder(x).squeeze(-1))
