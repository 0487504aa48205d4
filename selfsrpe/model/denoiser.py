"""The ε-network of the canonical-shape diffusion (paper Sec. 3.3) and its ControlNet refinement.

``Denoiser`` predicts the noise eps of the instance points x_t (B, N, 3, NOCS frame) at integer
timesteps t (B,), conditioned on the category prior P_r (B, Nr, 3, NOCS frame), which is part of
the seed cloud at every level and is never diffused. Structure (Fig. 2, bottom):

- embeddings: per-point MLP of x_t and of P_r, plus the sinusoidal timestep embedding + MLP (Eq. 15);
- four down stages, each halving x's points by plain downsampling (FPS, no SGS: the noisy
  points carry no shape semantics yet) and applying the SE(3) block without its group branch
  over the x points and the prior (the prior points are the seeds);
- four ORT-Deconv blocks: features of the coarser level interpolated to the finer one (inverse
  distance, 3 nearest), concatenated with that level's skip connection, fused, then the same
  SE(3) block; and a shared MLP head on (features, x_t) -> eps. With ``prior_offsets`` k > 0
  (ours), the offsets from each x_t point to its k nearest prior points join x_t at the point
  embedding and at the head. With ``shape_space: deformation`` (ours, ``selfsrpe.diffusion.shape_space``)
  the scaled offsets (x_t - anchors) / deformation_scale join them too.

``RefinedDenoiser`` is the refinement phase (ControlNet, Zhang et al. 2023): the pretrained
network is locked, a trainable copy of its four down stages takes its input features plus a 1x1
zero convolution of the shape/observation latent f, and the copy's four outputs pass through
1x1 zero convolutions into the locked network's four decoder inputs (the skips of levels 1-3
and the bottleneck). With every zero convolution at zero the refined output equals the
pretrained one exactly. Ablations: ``zero_convolution`` off starts those 1x1 convolutions at
PyTorch's default random init; ``trainable_copy`` off adds the (zero-convolved) latent to the
four decoder inputs directly, leaving the base network unlocked.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import torch
from torch import nn

from selfsrpe.model.config import AblationConfig, DenoiserConfig
from selfsrpe.model.embedding import shared_mlp
from selfsrpe.diffusion.shape_space import ShapeSpace
from selfsrpe.model.point_ops import farthest_point_sample, gather_points, interpolate, knn
from selfsrpe.model.sampling import uniform_sample
from selfsrpe.model.transformer import FeedForward, SE3Block


def sinusoidal_embedding(t: torch.Tensor, channels: int, base: float = 10000.0) -> torch.Tensor:
    """(B,) timesteps -> (B, channels): [sin(w_i t), cos(w_i t)], w_i = base^(-i / (channels / 2))."""
    half = channels // 2
    freqs = base ** (-torch.arange(half, dtype=torch.float64, device=t.device) / half)
    angles = t.to(torch.float64)[:, None] * freqs[None]
    return torch.cat([angles.sin(), angles.cos()], dim=-1).to(torch.get_default_dtype())


class TimeEmbedding(nn.Module):
    """Eq. 15: sinusoidal pairs then an MLP, (B,) int timesteps -> (B, channels)."""

    def __init__(self, time_channels: int, channels: int, base: float):
        super().__init__()
        self.time_channels, self.base = time_channels, base
        self.mlp = nn.Sequential(nn.Linear(time_channels, channels), nn.ReLU(), nn.Linear(channels, channels))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        emb = sinusoidal_embedding(t, self.time_channels, self.base).to(self.mlp[0].weight.dtype)
        return self.mlp(emb)


@dataclasses.dataclass
class Level:
    """One resolution of the x points: xyz (B, N_l, 3), features (B, N_l, C), prior features (B, Nr, C)."""

    xyz: torch.Tensor
    features: torch.Tensor
    prior_features: torch.Tensor


def _all_valid(x: torch.Tensor) -> torch.Tensor:
    return torch.ones(x.shape[:2], dtype=torch.bool, device=x.device)


class DownStage(nn.Module):
    """Halve the x points, then SE(3) block (no group branch) over x points + prior, with time."""

    def __init__(self, config: DenoiserConfig, radius: float, ablation: AblationConfig):
        super().__init__()
        c = config.channels
        self.downsampling = config.downsampling
        self.block = SE3Block(c, radius, config.neighbours, config.kernel_points, ablation, group_branch=False)
        self.time = nn.Linear(c, c)
        self.centre_norm, self.centre_ff = nn.LayerNorm(c), FeedForward(c)
        self.prior_norm, self.prior_ff = nn.LayerNorm(c), FeedForward(c)

    def keep(self, xyz: torch.Tensor) -> torch.Tensor:
        count = math.ceil(xyz.shape[1] / 2)
        if self.downsampling == "fps":
            return farthest_point_sample(xyz, count)
        return uniform_sample(_all_valid(xyz), count)

    def drop_prior_update(self) -> None:
        """Remove the layers that update the prior features (for a stage whose output prior
        features nobody reads: the control copy's last stage), so every parameter left learns."""
        self.block.seed_branch = False
        for name in ("seed_radial", "seed_graph", "seed_fuse", "seed_abstraction"):
            if hasattr(self.block, name):
                delattr(self.block, name)
        del self.prior_norm, self.prior_ff

    def forward(self, level: Level, prior_xyz: torch.Tensor, time: torch.Tensor, kept: torch.Tensor) -> Level:
        centres = gather_points(level.xyz, kept)
        centre_features = gather_points(level.features, kept) + self.time(time)[:, None]
        out_c, out_p, _ = self.block(centres, centre_features, level.xyz, level.features, _all_valid(level.xyz),
                                     prior_xyz, level.prior_features)
        prior = self.prior_ff(self.prior_norm(level.prior_features + out_p)) if self.block.seed_branch \
            else level.prior_features
        return Level(xyz=centres, features=self.centre_ff(self.centre_norm(centre_features + out_c)),
                     prior_features=prior)


class DeconvStage(nn.Module):
    """ORT-Deconv: upsample to the finer level, concatenate its skip, fuse, SE(3) block (no group)."""

    def __init__(self, config: DenoiserConfig, radius: float, ablation: AblationConfig):
        super().__init__()
        c = config.channels
        self.fuse = shared_mlp([2 * c, c])
        self.time = nn.Linear(c, c)
        self.block = SE3Block(c, radius, config.neighbours, config.kernel_points, ablation, group_branch=False,
                              seed_branch=False)
        self.norm, self.ff = nn.LayerNorm(c), FeedForward(c)

    def forward(self, coarse: Level, skip: Level, prior_xyz: torch.Tensor, time: torch.Tensor) -> Level:
        up = interpolate(coarse.xyz, coarse.features, skip.xyz)
        feats = self.fuse(torch.cat([up, skip.features], -1)) + self.time(time)[:, None]
        out, _, _ = self.block(skip.xyz, feats, skip.xyz, feats, _all_valid(skip.xyz), prior_xyz,
                               coarse.prior_features)
        return Level(xyz=skip.xyz, features=self.ff(self.norm(feats + out)), prior_features=coarse.prior_features)


class Denoiser(nn.Module):
    """eps_theta(x_t, P_r, t): (B, N, 3), (B, Nr, 3), (B,) -> (B, N, 3)."""

    def __init__(self, config: DenoiserConfig, ablation: AblationConfig):
        super().__init__()
        c = config.channels
        # Ablations of the ε-network's blocks follow the encoder's; seeds are the prior itself here.
        ablation = dataclasses.replace(ablation, seed_points=True)
        self.prior_offsets = config.prior_offsets
        self.space = ShapeSpace(config.shape_space, config.deformation_scale)
        self.anchored = self.space.anchored
        offsets = 3 * config.prior_offsets + 3 * self.anchored
        self.point_embedding = shared_mlp([3 + offsets, c, c])
        self.prior_embedding = shared_mlp([3, c, c])
        self.time_embedding = TimeEmbedding(config.time_channels, c, config.time_frequency_base)
        self.down = nn.ModuleList(DownStage(config, r, ablation) for r in config.radii)
        self.up = nn.ModuleList(DeconvStage(config, r, ablation) for r in reversed(config.radii))
        self.head = shared_mlp([c + 3 + offsets, c, c, 3], final_activation=False)

    def point_inputs(self, x_t: torch.Tensor, prior_xyz: torch.Tensor, anchors: torch.Tensor | None = None
                     ) -> torch.Tensor:
        """(B, N, 3 + 3k [+ 3]): x_t, then (``prior_offsets`` k > 0) the offsets to its k nearest
        prior points, nearest first, then (deformation space) (x_t - anchors) / deformation_scale.

        ``anchors`` (B, N, 3) is required in the deformation space and refused in the positions space.
        """
        if self.anchored != (anchors is not None):
            raise ValueError("the denoiser diffuses deformations: pass each point's anchor on the prior"
                             if self.anchored else "anchors were given to a denoiser that diffuses positions")
        parts = [x_t]
        if self.prior_offsets:
            idx, _ = knn(x_t, prior_xyz, min(self.prior_offsets, prior_xyz.shape[1]))
            parts.append((gather_points(prior_xyz, idx) - x_t[:, :, None]).flatten(2))
        if anchors is not None:
            parts.append(self.space.to_z(x_t, anchors))
        return parts[0] if len(parts) == 1 else torch.cat(parts, -1)

    def embed(self, x_t: torch.Tensor, prior_xyz: torch.Tensor, t: torch.Tensor, anchors: torch.Tensor | None = None
              ) -> tuple[Level, torch.Tensor, torch.Tensor]:
        """The level-0 features, the (B, C) time embedding and the point inputs (``point_inputs``,
        which the head reads again)."""
        time = self.time_embedding(t)
        inputs = self.point_inputs(x_t, prior_xyz, anchors)
        level = Level(xyz=x_t, features=self.point_embedding(inputs) + time[:, None],
                      prior_features=self.prior_embedding(prior_xyz) + time[:, None])
        return level, time, inputs

    def keep_indices(self, x_t: torch.Tensor) -> list[torch.Tensor]:
        """The points each down stage keeps (depends on x_t only, so a control copy can reuse it)."""
        kept, xyz = [], x_t
        for stage in self.down:
            idx = stage.keep(xyz)
            kept.append(idx)
            xyz = gather_points(xyz, idx)
        return kept

    def encode(self, level: Level, prior_xyz: torch.Tensor, time: torch.Tensor, kept: list[torch.Tensor],
               stages: nn.ModuleList | None = None) -> list[Level]:
        """Levels 0..4 (level 0 is the input), through ``stages`` (default: this network's own)."""
        levels = [level]
        for stage, idx in zip(stages if stages is not None else self.down, kept):
            levels.append(stage(levels[-1], prior_xyz, time, idx))
        return levels

    def decode(self, levels: list[Level], prior_xyz: torch.Tensor, time: torch.Tensor, inputs: torch.Tensor,
               residuals: list[torch.Tensor] | None = None) -> torch.Tensor:
        """ORT-Deconv from level 4 back to level 0, then the head on (features, ``inputs``: the point
        inputs from ``embed``); ``residuals`` (4, for levels 1..4) join the skips."""
        if residuals is not None:
            levels = [levels[0]] + [dataclasses.replace(lv, features=lv.features + r)
                                    for lv, r in zip(levels[1:], residuals)]
        current = levels[-1]
        for stage, skip in zip(self.up, reversed(levels[:-1])):
            current = stage(current, skip, prior_xyz, time)
        return self.head(torch.cat([current.features, inputs], -1))

    def forward(self, x_t: torch.Tensor, prior_xyz: torch.Tensor, t: torch.Tensor,
                anchors: torch.Tensor | None = None) -> torch.Tensor:
        """``anchors`` (B, N, 3): each point's anchor, in the deformation space only."""
        level, time, inputs = self.embed(x_t, prior_xyz, t, anchors)
        levels = self.encode(level, prior_xyz, time, self.keep_indices(x_t))
        return self.decode(levels, prior_xyz, time, inputs)


def _one_by_one(in_channels: int, out_channels: int, zero: bool) -> nn.Linear:
    """A 1x1 convolution over points (a Linear on the channel axis), zero-initialised if ``zero``."""
    conv = nn.Linear(in_channels, out_channels)
    if zero:
        nn.init.zeros_(conv.weight)
        nn.init.zeros_(conv.bias)
    return conv


class RefinedDenoiser(nn.Module):
    """eps_theta(x_t, f, P_r, t): the pretrained ``Denoiser`` plus the latent's control branch.

    ``base`` is wrapped, not copied; with ``ablation.trainable_copy`` its parameters are frozen
    (requires_grad False) and its four down stages are deep-copied into the trainable branch.
    """

    def __init__(self, base: Denoiser, latent_channels: int, ablation: AblationConfig):
        super().__init__()
        self.base = base
        c = base.point_embedding[0].out_features
        zero = ablation.zero_convolution
        self.trainable_copy = ablation.trainable_copy
        if self.trainable_copy:
            self.latent_in = _one_by_one(latent_channels, c, zero)
            for p in base.parameters():
                p.requires_grad_(False)
                p.grad = None  # a stale pretraining gradient would still count in norms and optimisers
            self.copy = copy.deepcopy(base.down)
            self.copy[-1].drop_prior_update()  # only the copy's point features join the skips
            for p in self.copy.parameters():
                p.requires_grad_(True)
            self.residual_out = nn.ModuleList(_one_by_one(c, c, zero) for _ in base.down)
        else:
            self.residual_out = nn.ModuleList(_one_by_one(latent_channels, c, zero) for _ in base.down)
        reference = base.point_embedding[0].weight
        self.to(device=reference.device, dtype=reference.dtype)  # new layers follow the base's dtype and device

    def forward(self, x_t: torch.Tensor, prior_xyz: torch.Tensor, t: torch.Tensor, latent: torch.Tensor,
                anchors: torch.Tensor | None = None) -> torch.Tensor:
        """(B, N, 3), (B, Nr, 3), (B,), (B, latent_channels) [, anchors (B, N, 3)] -> (B, N, 3)."""
        base = self.base
        level, time, inputs = base.embed(x_t, prior_xyz, t, anchors)
        kept = base.keep_indices(x_t)
        levels = base.encode(level, prior_xyz, time, kept)
        if self.trainable_copy:
            control_input = dataclasses.replace(level, features=level.features + self.latent_in(latent)[:, None])
            control = base.encode(control_input, prior_xyz, time, kept, stages=self.copy)[1:]
            residuals = [conv(lv.features) for conv, lv in zip(self.residual_out, control)]
        else:
            residuals = [conv(latent)[:, None] for conv in self.residual_out]
        return base.decode(levels, prior_xyz, time, inputs, residuals)
