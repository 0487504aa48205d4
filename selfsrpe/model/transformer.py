"""The Prior-Aware Pyramid 3D Point Transformer (paper Sec. 3.2): SGS + ORT, four stages.

Frames: observed points are the instance's partial cloud, normalised (centred on its centroid,
divided by its RMS radius; see ``selfsrpe.model.network``); prior points are in the NOCS frame
and enter the observed frame only as *seed points*. Shapes: B instances (padded batch with
masks), N_l observed points at stage l, Nr prior points, C channels, G = 60 group elements.

One stage E_{l+1}:
1. Shape-Guided Sampling keeps M = ceil(N_l / 2) of the stage's points as centres.
2. The seed generator places each prior point at the centroid of the k observed points whose
   features correlate most with its own (F_r . F_l), giving a complete seed cloud in the
   observed frame that carries the prior's features.
3. Neighbourhoods of radius r (Eq. 5): N1 — observed points around each seed; N2 — seeds around
   each centre; N4 — observed points around each centre; N3 = N4 u N2.
4. The SE(3) block: radial-kernel point convolution and scale-invariant graph convolution over
   N3 (centres) and N1 (seeds), and the group branch — lifting convolution over N4 with the
   fixed icosahedral kernel, then the group convolution over group neighbours — which yields
   the stage's group feature map F^(l+1) (B, M, C, G).
5. Multi-head attention: the prior's block features F_r' as queries, the centres' block
   features F_l' as keys, their stage features F_l as values (Eq. 11; torch's multi-head
   attention scales by sqrt(d / heads), Eq. 11 by sqrt(d)), with LayerNorm, Linear, ReLU and
   residuals. Its output has one row per prior point (Nr x d, as Eq. 11's shapes
   imply), so it updates the prior features carried to the next stage; the centres' features
   F_{l+1} come from the SE(3) block through the same residual / LayerNorm / feed-forward
   pattern, and reach the prior through the next stage's seeds and attention.

Everything the sampling, seeding and neighbourhoods depend on is rotation invariant, so rotating
the input by a group element rotates every point set, keeps every index set and permutes the
group axis of every F^(l) by left translation; the tests check this to float64 precision.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import nn

from selfsrpe.model.config import AblationConfig, EncoderConfig
from selfsrpe.model.embedding import ObservationEmbedding, PriorEmbedding, masked_max, shared_mlp
from selfsrpe.model.group_layers import GroupConv, GroupLiftingPointConv
from selfsrpe.model.point_ops import gather_points, knn
from selfsrpe.model.radial_layers import RadialKernelPointConv, ScaleInvariantGraphConv, radial_kernels
from selfsrpe.model.sampling import kept_mask, sample_points

GROUP_ORDER = 60


def ball_neighbours(query: torch.Tensor, reference: torch.Tensor, radius: float, k: int,
                    reference_mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Up to k reference points within ``radius`` (<= r) of each query: (B, Q, k) indices, mask.

    Unlike ``point_ops.ball_query`` an empty ball stays empty (all slots masked): a seed far from
    every observed point must not borrow a neighbour from across the object.
    """
    k = min(k, reference.shape[1])
    idx, dist = knn(query, reference, k, reference_mask)
    return idx, dist <= radius * radius


@dataclasses.dataclass
class Neighbourhood:
    """Gathered neighbours of M balls: xyz (B, M, k, 3), features (B, M, k, C), mask (B, M, k)."""

    xyz: torch.Tensor
    features: torch.Tensor
    mask: torch.Tensor

    @staticmethod
    def gather(xyz: torch.Tensor, features: torch.Tensor, idx: torch.Tensor, mask: torch.Tensor) -> "Neighbourhood":
        return Neighbourhood(gather_points(xyz, idx), gather_points(features, idx), mask)

    def union(self, other: "Neighbourhood") -> "Neighbourhood":
        return Neighbourhood(torch.cat([self.xyz, other.xyz], 2), torch.cat([self.features, other.features], 2),
                             torch.cat([self.mask, other.mask], 2))


def generate_seeds(xyz: torch.Tensor, features: torch.Tensor, mask: torch.Tensor, prior_features: torch.Tensor,
                   k: int) -> torch.Tensor:
    """(B, Nr, 3) seed points: each prior point at the centroid of its k most correlated observed points.

    Correlation is the feature inner product F_r . F_l / sqrt(C); padded observed points never count.
    The centroid is weighted by the softmax of the k correlations rather than plain (the paper's
    wording): a plain mean passes no gradient to the features that chose the points, and prior
    points that pick the same k references would collapse onto one seed, whose copies then tie
    in every neighbourhood search.
    """
    k = min(k, xyz.shape[1])
    corr = torch.einsum("brc,bnc->brn", prior_features, features) / math.sqrt(features.shape[-1])
    corr = corr.masked_fill(~mask[:, None, :], -float("inf"))
    top_corr, top = torch.topk(corr, k, dim=-1)  # (B, Nr, k)
    weight = torch.softmax(top_corr, dim=-1).nan_to_num(0.0)[..., None]  # padded slots: exp(-inf) = 0
    return (gather_points(xyz, top) * weight).sum(2)


class SE3Block(nn.Module):
    """Radial-kernel point conv + scale-invariant graph conv (+ the group branch), per the switches.

    ``group_branch=False`` is the ORT-Deconv variant of the ε-network; ``seed_branch=False`` skips
    the update of the seed (prior) features over N1 where nothing reads it. With
    ``ablation.se3_block`` off the block is a PointNet++-style set abstraction on relative
    coordinates and the group features (if asked for) are its features copied to every element.
    """

    def __init__(self, channels: int, radius: float, neighbours: int, kernel_points: int,
                 ablation: AblationConfig, group_branch: bool, group_neighbours: int = 12, seed_branch: bool = True):
        super().__init__()
        self.radius, self.neighbours, self.kernel_points = radius, neighbours, kernel_points
        self.ablation, self.group_branch, self.seed_branch = ablation, group_branch, seed_branch
        c = channels
        if not ablation.se3_block:
            self.centre_abstraction = shared_mlp([c + 3, c, c])
            if seed_branch:
                self.seed_abstraction = shared_mlp([c + 3, c, c])
            return
        parts = 1 + ablation.radial_kernel_layer + ablation.scale_invariant_layer + group_branch
        if ablation.radial_kernel_layer:
            self.centre_radial = RadialKernelPointConv(c, c, kernel_points, radius)
            if seed_branch:
                self.seed_radial = RadialKernelPointConv(c, c, kernel_points, radius)
        if ablation.scale_invariant_layer:
            self.centre_graph = ScaleInvariantGraphConv(c, c)
            if seed_branch:
                self.seed_graph = ScaleInvariantGraphConv(c, c)
        if group_branch:
            self.lifting = GroupLiftingPointConv(c, c, radius)
            if ablation.group_layer:
                self.group_conv = GroupConv(c, c, group_neighbours)
        self.centre_fuse = shared_mlp([parts * c, c], final_activation=False)
        if seed_branch:
            self.seed_fuse = shared_mlp([(parts - group_branch) * c, c], final_activation=False)

    def _invariant(self, which: str, centres, centre_features, hood: Neighbourhood) -> list[torch.Tensor]:
        out = []
        if not (self.ablation.radial_kernel_layer or self.ablation.scale_invariant_layer):
            return out
        kernels = radial_kernels(centres, centre_features, hood.xyz, hood.features, hood.mask, self.kernel_points,
                                 self.radius)
        if self.ablation.radial_kernel_layer:
            out.append(getattr(self, f"{which}_radial")(centres, hood.xyz, hood.features, hood.mask, kernels))
        if self.ablation.scale_invariant_layer:
            out.append(getattr(self, f"{which}_graph")(centres, centre_features, kernels))
        return out

    def _abstraction(self, mlp: nn.Module, centres: torch.Tensor, hood: Neighbourhood) -> torch.Tensor:
        rel = (hood.xyz - centres.unsqueeze(2)) / self.radius
        pooled = masked_max(mlp(torch.cat([hood.features, rel], -1)), hood.mask[..., None], dim=2)
        return pooled * hood.mask.any(-1, keepdim=True)  # an empty ball gives zeros, not -1e9

    def forward(self, centres: torch.Tensor, centre_features: torch.Tensor, points: torch.Tensor,
                point_features: torch.Tensor, point_mask: torch.Tensor, seeds: torch.Tensor | None,
                seed_features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Centres (B, M, 3) with features (B, M, C) among ``points`` (B, N, 3), their features
        (B, N, C) and mask (B, N); ``seeds`` (B, Nr, 3) or None (no seed points) with features
        (B, Nr, C). Returns the centres' block features F_l' (B, M, C), the seeds' F_r' (B, Nr, C)
        and the group features (B, M, C, G) (None without the group branch)."""
        idx4, mask4 = ball_neighbours(centres, points, self.radius, self.neighbours, point_mask)
        n4 = Neighbourhood.gather(points, point_features, idx4, mask4)
        n3 = n4
        update_seeds = seeds is not None and self.seed_branch
        if seeds is not None:
            idx2, mask2 = ball_neighbours(centres, seeds, self.radius, self.neighbours)
            n3 = n4.union(Neighbourhood.gather(seeds, seed_features, idx2, mask2))
        if update_seeds:
            idx1, mask1 = ball_neighbours(seeds, points, self.radius, self.neighbours, point_mask)
            n1 = Neighbourhood.gather(points, point_features, idx1, mask1)
        if not self.ablation.se3_block:
            centre_out = self._abstraction(self.centre_abstraction, centres, n3)
            seed_out = self._abstraction(self.seed_abstraction, seeds, n1) if update_seeds else seed_features
            group = centre_out.unsqueeze(-1).expand(-1, -1, -1, GROUP_ORDER) if self.group_branch else None
            return centre_out, seed_out, group
        parts = [centre_features] + self._invariant("centre", centres, centre_features, n3)
        group = None
        if self.group_branch:
            group = torch.relu(self.lifting(points, point_features, centres, idx4, mask4))
            if self.ablation.group_layer:
                group = torch.relu(self.group_conv(group))
            parts.append(group.max(dim=-1).values)  # invariant: max over the group axis
        centre_out = self.centre_fuse(torch.cat(parts, -1))
        if not update_seeds:  # no seed points (nothing to convolve the prior over) or no seed branch
            seed_out = seed_features
        else:
            seed_out = self.seed_fuse(torch.cat([seed_features] + self._invariant("seed", seeds, seed_features, n1), -1))
        return centre_out, seed_out, group


class FeedForward(nn.Module):
    """x -> LayerNorm(x + Linear(ReLU(Linear(x))))."""

    def __init__(self, channels: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(channels, 2 * channels), nn.ReLU(), nn.Linear(2 * channels, channels))
        self.norm = nn.LayerNorm(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(x + self.mlp(x))


@dataclasses.dataclass
class StageOutput:
    """One stage's results: centres xyz (B, M, 3), mask (B, M), F_{l+1} (B, M, C), the group
    features F^(l+1) (B, M, C, G), the updated prior features (B, Nr, C), the seed points
    (B, Nr, 3) or None, and the indices (B, M) of the kept points in the stage's input."""

    xyz: torch.Tensor
    mask: torch.Tensor
    features: torch.Tensor
    group_features: torch.Tensor
    prior_features: torch.Tensor
    seeds: torch.Tensor | None
    kept: torch.Tensor


class TransformerStage(nn.Module):
    """E_{l+1} = SGS + ORT (see the module docstring)."""

    def __init__(self, config: EncoderConfig, radius: float, ablation: AblationConfig):
        super().__init__()
        c = config.channels
        self.config, self.ablation = config, ablation
        self.block = SE3Block(c, radius, config.neighbours, config.kernel_points, ablation, group_branch=True,
                              group_neighbours=config.group_neighbours, seed_branch=ablation.seed_points)
        self.attention = nn.MultiheadAttention(c, config.attention_heads, batch_first=True)
        if not ablation.seed_points:
            # Without seeds no convolution sees the prior: the centres attend to it instead, so the
            # ablation removes the seeds, not the prior.
            self.prior_to_centres = nn.MultiheadAttention(c, config.attention_heads, batch_first=True)
        self.prior_norm = nn.LayerNorm(c)
        self.prior_ff = FeedForward(c)
        self.centre_norm = nn.LayerNorm(c)
        self.centre_ff = FeedForward(c)

    def forward(self, xyz: torch.Tensor, features: torch.Tensor, mask: torch.Tensor, prior_features: torch.Tensor,
                generator: torch.Generator | None = None) -> StageOutput:
        """(B, N, 3) points, (B, N, C) features, (B, N) mask, (B, Nr, C) prior features.

        The stage keeps ceil(N / 2) samples of the padded width N (fixed tensor shapes): a cloud
        with fewer valid points than that keeps all of them, and padding fills the rest. Batches
        built by ``InstanceBatch.from_clouds`` always have N = ``observed_points``, so an
        instance's result does not depend on the other instances in its batch.
        """
        count = math.ceil(xyz.shape[1] / 2)
        kept = sample_points(self.ablation.sampling, xyz, features, mask, prior_features, count, generator)
        centres, centre_features = gather_points(xyz, kept), gather_points(features, kept)
        centre_mask = kept_mask(mask, kept)
        seeds = None
        if self.ablation.seed_points:
            seeds = generate_seeds(xyz, features, mask, prior_features, self.config.seed_neighbours)
        block_centres, block_prior, group = self.block(centres, centre_features, xyz, features, mask, seeds,
                                                       prior_features)
        attended, _ = self.attention(block_prior, block_centres, centre_features, key_padding_mask=~centre_mask,
                                     need_weights=False)
        prior_next = self.prior_ff(self.prior_norm(block_prior + attended))
        update = block_centres
        if not self.ablation.seed_points:
            update = update + self.prior_to_centres(block_centres, prior_features, prior_features, need_weights=False)[0]
        centre_next = self.centre_ff(self.centre_norm(centre_features + update))
        return StageOutput(xyz=centres, mask=centre_mask, features=centre_next, group_features=group,
                           prior_features=prior_next, seeds=seeds, kept=kept)


@dataclasses.dataclass
class EncoderOutput:
    """F_0 (B, N0, C), F_r (B, Nr, C) and the four stages' outputs, first to last."""

    observed_embedding: torch.Tensor
    prior_embedding: torch.Tensor
    stages: list[StageOutput]


class PriorAwarePyramidTransformer(nn.Module):
    """PointNet embeddings F_0, F_r, then one ``TransformerStage`` per configured radius."""

    def __init__(self, config: EncoderConfig, ablation: AblationConfig):
        super().__init__()
        self.observed_embedding = ObservationEmbedding(config.channels, config.embedding_neighbours,
                                                       config.colour_channels)
        self.prior_embedding = PriorEmbedding(config.channels, config.embedding_neighbours)
        self.stages = nn.ModuleList(TransformerStage(config, r, ablation) for r in config.radii)

    def forward(self, xyz: torch.Tensor, normals: torch.Tensor, mask: torch.Tensor, prior_xyz: torch.Tensor,
                generator: torch.Generator | None = None, colours: torch.Tensor | None = None) -> EncoderOutput:
        """(B, N0, 3) normalised observed points, (B, N0, 3) unit normals, (B, N0) mask, (B, Nr, 3) prior
        (NOCS), optional (B, N0, E) colours."""
        f0 = self.observed_embedding(xyz, normals, mask, colours)
        fr = self.prior_embedding(prior_xyz)
        stages: list[StageOutput] = []
        points, feats, valid, prior_feats = xyz, f0, mask, fr
        for stage in self.stages:
            out = stage(points, feats, valid, prior_feats, generator)
            stages.append(out)
            points, feats, valid, prior_feats = out.xyz, out.features, out.mask, out.prior_features
        return EncoderOutput(observed_embedding=f0, prior_embedding=fr, stages=stages)
