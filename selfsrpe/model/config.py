"""Typed configuration of the Self-SRPE network, defaults in one place, loadable from YAML.

The defaults are a small model that trains on 2 CPU cores; every size scales up by
configuration. ``AblationConfig`` holds the switches of the paper's ablation tables (Tab. 6-8):
each named component can be turned off, and the point-sampling rule can be swapped.

Lengths (``radii``) are in units of the observed cloud's RMS radius about its centroid (the
encoder normalises each instance by its centroid and RMS radius, which keeps the features
invariant to translation and lets one radius serve a can and a laptop alike); the ε-network's
radii are in NOCS units (the canonical frame, bounding-box diagonal 1).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from simgen import Y_SYMMETRIC_CATEGORIES
from simgen.config import ConfigError, load_dataclass, load_yaml_mapping
from selfsrpe.diffusion.schedule import ScheduleConfig
from selfsrpe.diffusion.shape_space import SHAPE_SPACES
from selfsrpe.model.pose_refinement import RefinementConfig
from selfsrpe.model.pose_score import ScoreConfig

SAMPLING_MODES = ("shape_guided", "fps", "random", "uniform")


@dataclasses.dataclass(frozen=True)
class AblationConfig:
    """Switches for the paper's ablations; all True / "shape_guided" is the full method.

    - radial_kernel_layer: the point convolution with radial kernels (invariant branch).
    - scale_invariant_layer: the 3D scale-invariant graph convolution.
    - group_layer: the SE(3) group convolution over group neighbours (the lifting convolution that
      makes group features stays: without it there would be nothing to pose).
    - se3_block: the whole SE(3) block; off, each stage is a plain PointNet++-style set abstraction
      on relative coordinates and the group features are its features copied to every element.
    - seed_points: the seed generator; off, the convolutions see observed points only and the
      centres take the prior's features by attention (queries: centres; keys, values: prior).
    - sampling: shape_guided (SGS) | fps | random | uniform (every other point in stored order).
    - zero_convolution: off, the control branch's 1x1 convolutions start random, not at zero.
    - trainable_copy: off, the latent enters the base ε-network's skips directly (no copy).
    - latent_condition: off, the shape/observation latent f is replaced by zeros (the refine phase
      then trains the control branch without the observation: the paper's "no latent" row).

    The ε-network's blocks follow the same layer switches (they are the SE(3) block without its
    group branch), so turning off both the radial-kernel and the scale-invariant layer leaves
    them reading no neighbour at all: the ε-network then ignores the prior.
    """

    radial_kernel_layer: bool = True
    scale_invariant_layer: bool = True
    group_layer: bool = True
    se3_block: bool = True
    seed_points: bool = True
    sampling: str = "shape_guided"
    zero_convolution: bool = True
    trainable_copy: bool = True
    latent_condition: bool = True

    def __post_init__(self) -> None:
        if self.sampling not in SAMPLING_MODES:
            raise ConfigError(f"sampling: unknown mode {self.sampling!r}; accepted: {', '.join(SAMPLING_MODES)}")


@dataclasses.dataclass(frozen=True)
class EncoderConfig:
    """The Prior-Aware Pyramid 3D Point Transformer.

    channels: feature width d of F_l, F_r and of the group features (points x d x 60).
    radii: ball radius r of each stage (one per stage; four stages in the paper).
    neighbours: ball-query slots per neighbourhood domain.
    kernel_points: radial kernel points per ball, the fixed centre included.
    seed_neighbours: observed points averaged into each seed point (k of the seed generator).
    embedding_neighbours: kNN patch size of the PointNet embeddings.
    attention_heads: heads of the multi-head attention (channels must divide by it).
    group_neighbours: group neighbours per element in the group convolution (EPN uses 12).
    latent_channels: width of the shape/observation latent f.
    head_channels: width of the pose and scale heads.
    colour_channels: per-point colour (or other invariant attribute) channels of the observed
    cloud fed to the embedding (P0 is N0 x 9 in the paper: xyz, normal, RGB); 0 = none.
    """

    channels: int = 32
    radii: tuple[float, ...] = (0.35, 0.5, 0.75, 1.1)
    neighbours: int = 16
    kernel_points: int = 8
    seed_neighbours: int = 8
    embedding_neighbours: int = 12
    attention_heads: int = 4
    group_neighbours: int = 12
    latent_channels: int = 64
    head_channels: int = 64
    colour_channels: int = 0

    def __post_init__(self) -> None:
        for name in ("channels", "neighbours", "kernel_points", "seed_neighbours", "embedding_neighbours",
                     "attention_heads", "latent_channels", "head_channels"):
            if getattr(self, name) < 1:
                raise ConfigError(f"encoder.{name}: must be >= 1, got {getattr(self, name)}")
        if not self.radii or any(r <= 0 for r in self.radii):
            raise ConfigError(f"encoder.radii: need one positive radius per stage, got {list(self.radii)}")
        if self.channels % self.attention_heads:
            raise ConfigError(f"encoder.channels ({self.channels}) must be divisible by attention_heads "
                              f"({self.attention_heads})")
        if self.colour_channels < 0:
            raise ConfigError(f"encoder.colour_channels: must be >= 0, got {self.colour_channels}")
        if self.kernel_points < 2:
            raise ConfigError(f"encoder.kernel_points: need the centre and at least one radial point, "
                              f"got {self.kernel_points}")
        if not 1 <= self.group_neighbours <= 59:
            raise ConfigError(f"encoder.group_neighbours: must be in 1..59, got {self.group_neighbours}")


@dataclasses.dataclass(frozen=True)
class DenoiserConfig:
    """The ε-network (four down stages, four ORT-Deconv blocks, shared MLP head).

    radii: per stage, NOCS units; large enough that balls around x_t at high noise (std ~1) still
    hold points of the prior or of x. downsampling: fps | uniform (the paper: plain downsampling, no SGS).
    time_frequency_base: the sinusoidal timestep embedding uses frequencies base^(-i / (d/2)),
    i = 0..d/2-1 (the transformer / DDPM form). The default 100 lets the slowest pair turn by
    about 1.3 rad over T = 100 steps; the transformer's 10000 suits T = 1000 and would leave
    half the channels nearly constant here. The paper prints 1 / 10^(i/d), whose frequencies all
    lie in [0.32, 1] rad per step; a base of 10 ** 0.5 gives that spread.
    prior_offsets: ours, 0 (the default) = off, the paper's network. With k > 0, the offsets from
    each point of x_t to its k nearest prior points (NOCS frame, nearest first) join the input of
    the point embedding and of the head: the radial layers see distances only, so without them the
    head has to infer from x_t's absolute position in which direction the surface lies.
    shape_space: what is diffused (``selfsrpe.diffusion.shape_space``): ``positions`` (the default,
    the paper's written equations) or ``deformation`` (ours: each point's offset from its anchor on
    the prior, divided by ``deformation_scale`` in NOCS units; the scaled offset joins the inputs
    of the point embedding and of the head).
    """

    channels: int = 32
    radii: tuple[float, ...] = (0.2, 0.3, 0.45, 0.7)
    neighbours: int = 16
    kernel_points: int = 6
    time_channels: int = 32
    time_frequency_base: float = 100.0
    downsampling: str = "fps"
    prior_offsets: int = 0
    shape_space: str = "positions"
    deformation_scale: float = 0.025

    def __post_init__(self) -> None:
        if self.shape_space not in SHAPE_SPACES:
            raise ConfigError(f"denoiser.shape_space: unknown space {self.shape_space!r}; accepted: "
                              f"{', '.join(SHAPE_SPACES)}")
        if not self.deformation_scale > 0:
            raise ConfigError(f"denoiser.deformation_scale: must be > 0 (NOCS units), got {self.deformation_scale}")
        if self.prior_offsets < 0:
            raise ConfigError(f"denoiser.prior_offsets: must be >= 0 (0 = off), got {self.prior_offsets}")
        if self.downsampling not in ("fps", "uniform"):
            raise ConfigError(f"denoiser.downsampling: unknown mode {self.downsampling!r}; accepted: fps, uniform")
        if not self.radii or any(r <= 0 for r in self.radii):
            raise ConfigError(f"denoiser.radii: need one positive radius per stage, got {list(self.radii)}")
        if self.kernel_points < 2:
            raise ConfigError(f"denoiser.kernel_points: need at least 2, got {self.kernel_points}")
        if self.time_channels % 2:
            raise ConfigError(f"denoiser.time_channels must be even, got {self.time_channels}")


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Everything that defines a Self-SRPE network.

    observed_points: points per observed instance fed to the encoder (resampled to this count).
    prior_points: points of the category prior P_r. shape_points: M, points of the reconstructed
    canonical shape. diffusion: the variance schedule (T = 100, beta 1e-4 -> 0.05 by default).
    fast_steps: steps of the few-step (DDIM) sampler. pairing: "all" scores the
    G x G pose/scale pairs of Eq. 14, "diagonal" only each element's own pair. selection_points:
    the Chamfer distance of Eq. 13 is scored on farthest-point subsets of this many points of the
    shape and of the observed cloud (3600 pairs x 256 x 256 points would cost seconds on a CPU);
    0 scores on every point. score: the selection score (``selfsrpe.model.pose_score``; the
    default "chamfer" is Eq. 13, a trained model uses the score its training optimised).
    refinement: test-time descent on that score from the best pairs (``pose_refinement``; off by
    default, as in the paper). pose_shape: the canonical shape that selection and refinement pose
    against the cloud (and whose extents give the box): the diffusion "reconstruction" (the paper)
    or the category "prior" (for decoders not trained far enough to beat the prior; the
    reconstruction is still returned as the shape estimate). polish_iterations: after selection
    and refinement, that many iterations of rotation-locked fine ICP of the posed shape on the
    whole cloud and the depth image refit scale and translation only (``IcpEstimator.polish``,
    surface distances; ours, not the paper's). It runs in ``NetworkEstimator``, which has the
    view's depth image; ``SelfSRPE.estimate`` ignores it. 0 (the default) turns it off.
    ray_alignment: after the polish (or alone), move each translation along its camera ray so that
    the raw cloud's depth noise straddles the posed shape's facing surface
    (``selfsrpe.registration.ray_alignment``; ours). Also in ``NetworkEstimator`` only; False
    (the default) turns it off.
    table_contact: last, stretch each upright estimate's posed shape along its vertical NOCS axis
    so that its top stays and its bottom touches the table, z = 0 of the view's
    ``camera_to_world`` (``selfsrpe.registration.table_contact``; ours). ``NetworkEstimator`` only;
    False (the default) turns it off.
    silhouette_width: categories (symmetric about NOCS y) whose upright estimates get their
    horizontal NOCS axes rescaled to the observed outline's width across the view, after the
    table contact (``selfsrpe.registration.silhouette_width``; ours). ``NetworkEstimator`` only;
    empty (the default) turns it off.
    lid_angle: first of these box steps, turn a laptop's lid about its hinge to the observed cloud
    (``selfsrpe.registration.lid_angle``; ours: the prior has one lid angle, the instances many).
    ``NetworkEstimator`` only; False (the default) turns it off.
    level_upright_deg: before all of these, turn each estimate whose NOCS axis nearest to world up
    is within this many degrees of it so that the axis is exactly vertical
    (``selfsrpe.registration.level``; ours: the recipes but pile stand objects on the table).
    ``NetworkEstimator`` only; 0 (the default) turns it off.
    """

    observed_points: int = 256
    prior_points: int = 256
    shape_points: int = 256
    fast_steps: int = 10
    pairing: str = "all"
    selection_points: int = 64
    encoder: EncoderConfig = EncoderConfig()
    denoiser: DenoiserConfig = DenoiserConfig()
    diffusion: ScheduleConfig = ScheduleConfig()
    ablation: AblationConfig = AblationConfig()
    score: ScoreConfig = ScoreConfig()
    refinement: RefinementConfig = RefinementConfig()
    pose_shape: str = "reconstruction"
    polish_iterations: int = 0
    ray_alignment: bool = False
    table_contact: bool = False
    silhouette_width: tuple[str, ...] = ()
    lid_angle: bool = False
    level_upright_deg: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.level_upright_deg < 45.0:
            raise ConfigError(f"level_upright_deg: must be in [0, 45) degrees, got {self.level_upright_deg}")
        object.__setattr__(self, "silhouette_width", tuple(str(c) for c in self.silhouette_width))
        wrong = sorted(set(self.silhouette_width) - Y_SYMMETRIC_CATEGORIES)
        if wrong:
            raise ConfigError(f"silhouette_width: {wrong} not symmetric about y; "
                              f"accepted: {sorted(Y_SYMMETRIC_CATEGORIES)}")
        if self.polish_iterations < 0:
            raise ConfigError(f"polish_iterations: must be >= 0 (0 = off), got {self.polish_iterations}")
        if self.pose_shape not in ("reconstruction", "prior"):
            raise ConfigError(f"pose_shape: unknown {self.pose_shape!r}; accepted: reconstruction, prior")
        if self.selection_points < 0:
            raise ConfigError(f"selection_points: must be >= 0 (0 = every point), got {self.selection_points}")
        for name in ("observed_points", "prior_points", "shape_points", "fast_steps"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name}: must be >= 1, got {getattr(self, name)}")
        if self.pairing not in ("all", "diagonal"):
            raise ConfigError(f"pairing: unknown {self.pairing!r}; accepted: all, diagonal")
        if self.fast_steps > self.diffusion.num_steps:
            raise ConfigError(f"fast_steps ({self.fast_steps}) exceeds diffusion.num_steps ({self.diffusion.num_steps})")
        stages = len(self.encoder.radii)
        if self.observed_points < 2**stages:
            raise ConfigError(f"observed_points ({self.observed_points}) too few for {stages} halving stages")


def load_model_config(path: str | Path) -> ModelConfig:
    """Read a ModelConfig from YAML; unknown keys are rejected with their dotted path."""
    return load_dataclass(ModelConfig, load_yaml_mapping(path), str(path))
