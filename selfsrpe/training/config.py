"""Typed training configuration (YAML, unknown keys rejected), defaults in one place.

A run has two phases (paper Alg. 1, Sec. 3.5): ``pretrain`` trains the base ε-network with the
category prior as its conditioner; ``refine`` locks it behind the zero-convolution trainable copy
and conditions on the latent f. The pose and size heads have no loss in the paper; ours
(docs/training.md) are the terms of ``LossWeights``, each switchable per phase by a zero weight.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from simgen.config import ConfigError, load_dataclass, load_yaml_mapping
from selfsrpe.model.config import ModelConfig
from selfsrpe.model.pose_score import ScoreConfig


@dataclasses.dataclass(frozen=True)
class LossWeights:
    """Weights of the training terms (0 switches a term off).

    diffusion: the paper's DDPM ε-loss (Eq. L-pre / L-all).
    render_pose: pose/size regression on self-renders of the category prior (we pose and render the
        prior ourselves, so the pose is known without ground truth): rotation, translation, log scale.
    observed_score: winner-take-all over the hypotheses of the pose score
        (``selfsrpe.model.pose_score``) between the posed prior and the observed cloud.
    """

    diffusion: float = 1.0
    render_pose: float = 1.0
    observed_score: float = 0.5

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if getattr(self, f.name) < 0:
                raise ConfigError(f"losses.{f.name}: must be >= 0, got {getattr(self, f.name)}")


@dataclasses.dataclass(frozen=True)
class PhaseConfig:
    """One phase: ``steps`` optimiser steps at learning rate ``learning_rate`` (linear warm-up over
    ``warmup_steps``, then cosine decay to 10 %), with these loss weights."""

    steps: int = 200
    learning_rate: float = 1e-3
    warmup_steps: int = 20
    losses: LossWeights = LossWeights()

    def __post_init__(self) -> None:
        if self.steps < 0 or self.warmup_steps < 0 or self.learning_rate <= 0:
            raise ConfigError(f"phase: need steps >= 0, warmup_steps >= 0, learning_rate > 0, got {self}")


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """Self-renders of the category priors (the render_pose term; docs/training.md).

    upright_fraction: share of renders standing upright (prior y axis along the world's up axis of a
        real view, any yaw); the rest get a uniformly random rotation.
    tilt_deg: random tilt of the upright ones. stretch: per-axis stretch range of the prior
        (instances differ from the prior; the stretched, re-normalised prior is the render's shape).
    depth_noise: std of the noise along the ray, metres at 1 m (grows with z^2).
    outlier_fraction: share of points moved along their ray by up to outlier_depth metres (mask noise).
    grid_cells / depth_tolerance: the z-buffer that keeps the visible points (finer than the score's).
    """

    upright_fraction: float = 0.9
    tilt_deg: float = 4.0
    stretch: tuple[float, float] = (0.8, 1.25)
    depth_noise: float = 0.002
    outlier_fraction: float = 0.03
    outlier_depth: float = 0.05
    grid_cells: int = 40
    depth_tolerance: float = 0.02

    def __post_init__(self) -> None:
        if not 0 <= self.upright_fraction <= 1 or self.outlier_fraction < 0 or self.outlier_fraction > 0.5:
            raise ConfigError(f"render: upright_fraction in [0, 1] and outlier_fraction in [0, 0.5], got {self}")
        if not 0 < self.stretch[0] <= self.stretch[1]:
            raise ConfigError(f"render.stretch: need 0 < low <= high, got {list(self.stretch)}")


@dataclasses.dataclass(frozen=True)
class TrainingConfig:
    """Everything a run needs besides its data.

    observed_per_step / rendered_per_step: observed instances and self-renders in each global batch.
    checkpoint_every: steps between checkpoints (and loss-curve pictures); log_every: steps between
    JSON-lines records. assign_angle_deg: the hypotheses whose group element is within this angle of
    a self-render's true rotation (and the nearest one always) regress to it. score_points: the
    observed_score term compares random subsets of this many cloud and prior points (0 = all).
    shape_fit_bounds: the per-axis stretch range of the refine phase's shape targets for observed
    instances (``objectives.fit_stretch``: the prior stretched to fit the cloud canonicalised by the
    winning hypothesis). A partial view fits a wide range badly: on 12 validation scenes the targets
    scored Chamfer 2.87 x 1e-3 against the true shapes with (0.7, 1.45), 2.07 with (0.9, 1.1), and the
    unstretched prior 2.22 (docs/training.md).
    """

    seed: int = 0
    model: ModelConfig = ModelConfig(score=ScoreConfig(kind="visible", upright_weight=0.5))
    pretrain: PhaseConfig = PhaseConfig()
    refine: PhaseConfig = PhaseConfig(learning_rate=5e-4)
    render: RenderConfig = RenderConfig()
    observed_per_step: int = 6
    rendered_per_step: int = 6
    assign_angle_deg: float = 40.0
    score_points: int = 96
    shape_fit_bounds: tuple[float, float] = (0.7, 1.45)
    gradient_clip: float = 1.0
    checkpoint_every: int = 50
    log_every: int = 5
    threads: int = 0

    def __post_init__(self) -> None:
        if self.observed_per_step < 0 or self.rendered_per_step < 0 or self.observed_per_step + self.rendered_per_step < 1:
            raise ConfigError("observed_per_step + rendered_per_step must be >= 1 (both >= 0)")
        if self.checkpoint_every < 1 or self.log_every < 1:
            raise ConfigError("checkpoint_every and log_every must be >= 1")
        low, high = self.shape_fit_bounds
        if not 0 < low <= 1 <= high:
            raise ConfigError(f"shape_fit_bounds: need 0 < low <= 1 <= high, got {list(self.shape_fit_bounds)}")
        if self.seed < 0:
            raise ConfigError(f"seed: must be >= 0, got {self.seed}")

    @property
    def total_steps(self) -> int:
        return self.pretrain.steps + self.refine.steps


def load_training_config(path: str | Path | None) -> TrainingConfig:
    """The defaults, or a YAML file's values over them; unknown keys are errors with their dotted path."""
    if path is None:
        return TrainingConfig()
    return load_dataclass(TrainingConfig, load_yaml_mapping(path), str(path))
