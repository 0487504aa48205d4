"""The Self-SRPE network as an estimator: all instances of a view in one batched pass.

Reads only what a trainer may read (the view's partial clouds, normals and categories, and the
category priors). Each view's K instances are stacked into one padded ``InstanceBatch``
(clouds larger than ``observed_points`` are subsampled), reconstructed and posed by
``SelfSRPE.estimate``. Both the subsampling (numpy) and the diffusion noise (torch) come from
generators derived for that view alone, ``SeedSequence([seed, scene_index, view_index])``: a
view's estimate does not depend on the scenes estimated before it.

``score``: exp(-rms / (0.05 s)), where rms is the root-mean-square nearest-neighbour gap (both
directions) between the posed shape and the observed cloud and s the estimated scale; 1 is a
perfect fit and a gap of 5 % of the object's diagonal gives e^-1. It ranks detections for AP.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import numpy as np
import torch

from simgen.config import ConfigError, as_plain_dict, load_dataclass, load_yaml_mapping
from simgen.dataset.observation_reader import ViewObservation
from selfsrpe.data.batching import view_batch
from selfsrpe.estimators.base import InstanceEstimate, PerViewEstimator
from selfsrpe.estimators.icp import IcpEstimator
from selfsrpe.model.checkpoint import load_checkpoint
from selfsrpe.model.hypotheses import chamfer_squared, pose_shapes
from selfsrpe.model.network import SelfSRPE
from selfsrpe.model.pose_score import up_in_camera
from selfsrpe.randomness import item_generators, item_seed_sequence
from selfsrpe.registration.observed_box import fit_boxes_to_view
from selfsrpe.registration.visibility import DepthContext

CHECKPOINT_NAME = "model.pt"


@dataclasses.dataclass(frozen=True)
class NetworkEstimatorConfig:
    """Settings of a checkpoint estimator (``selfsrpe evaluate --estimator RUN --estimator-config FILE``).

    sampler: "fast" (DDIM, ``fast_steps``) or "full" (the T-step DDPM of Alg. 2). upright_weight:
    overrides the upright term of the checkpoint's selection score (``pose_score``); null keeps the
    trained value, 0 turns it off (recipes that pile objects at random). shape_weight: overrides
    the score's ``shape_weight`` (``pose_score.ScoreConfig``). refinement_steps,
    refinement_learning_rate and pose_shape: override the checkpoint's ``ModelConfig.refinement``
    steps and learning rate and ``pose_shape``. refinement_distinct_poses, refinement_yaw_candidates:
    override where the refinement starts come from (``RefinementConfig``). refinement_half_turn_restarts:
    overrides ``RefinementConfig.half_turn_restarts`` (the refined winner refined again from its half
    turns about its NOCS axes, the best kept). polish_iterations: overrides
    ``ModelConfig.polish_iterations`` (rotation-locked ICP of scale and translation after
    selection; 0 = off). ray_alignment: overrides ``ModelConfig.ray_alignment`` (the translation
    moved along the camera ray to centre the depth noise on the posed shape). table_contact:
    overrides ``ModelConfig.table_contact`` (upright boxes stretched down to the table).
    silhouette_width: overrides ``ModelConfig.silhouette_width`` (categories whose width is refit to
    the observed outline; [] turns it off). lid_angle: overrides ``ModelConfig.lid_angle`` (a laptop's
    lid turned about its hinge to the observed cloud). level_upright_deg: overrides
    ``ModelConfig.level_upright_deg`` (estimates within that many degrees of upright made exactly
    upright; 0 turns it off). fast_steps: overrides ``ModelConfig.fast_steps``
    (the DDIM sampler's steps). Null keeps the checkpoint's value. dense_posed_shape: report the
    dataset's whole category prior (2048 points) as the posed shape instead of the batch's subsample
    of it that the pose was fitted to (``ModelConfig.prior_points``, 256 for the shipped model); the
    same surface in the same NOCS frame, so the pose holds, and the box steps and a grasp planner
    see it densely (the default since 2026-12-25; false gives the subsample, as every figure measured
    before then had it). seed: diffusion noise and point subsampling, per view.
    """

    sampler: str = "fast"
    upright_weight: float | None = None
    shape_weight: float | None = None
    refinement_steps: int | None = None
    refinement_learning_rate: float | None = None
    pose_shape: str | None = None
    refinement_distinct_poses: bool | None = None
    refinement_yaw_candidates: int | None = None
    refinement_half_turn_restarts: bool | None = None
    polish_iterations: int | None = None
    ray_alignment: bool | None = None
    table_contact: bool | None = None
    silhouette_width: tuple[str, ...] | None = None
    lid_angle: bool | None = None
    level_upright_deg: float | None = None
    fast_steps: int | None = None
    dense_posed_shape: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if self.sampler not in ("fast", "full"):
            raise ConfigError(f"sampler: unknown {self.sampler!r}; accepted: fast, full")
        if self.level_upright_deg is not None and not 0.0 <= self.level_upright_deg < 45.0:
            raise ConfigError(f"level_upright_deg: must be in [0, 45) degrees (or null), got {self.level_upright_deg}")
        if self.upright_weight is not None and self.upright_weight < 0:
            raise ConfigError(f"upright_weight: must be >= 0 (or null), got {self.upright_weight}")
        if self.shape_weight is not None and not self.shape_weight > 0:
            raise ConfigError(f"shape_weight: must be > 0 (or null), got {self.shape_weight}")
        if self.refinement_learning_rate is not None and not self.refinement_learning_rate > 0:
            raise ConfigError(f"refinement_learning_rate: must be > 0 (or null), got {self.refinement_learning_rate}")
        if self.refinement_steps is not None and self.refinement_steps < 0:
            raise ConfigError(f"refinement_steps: must be >= 0 (or null), got {self.refinement_steps}")
        if self.pose_shape not in (None, "reconstruction", "prior"):
            raise ConfigError(f"pose_shape: unknown {self.pose_shape!r}; accepted: reconstruction, prior (or null)")
        if self.refinement_yaw_candidates is not None and self.refinement_yaw_candidates < 0:
            raise ConfigError(f"refinement_yaw_candidates: must be >= 0 (or null), got {self.refinement_yaw_candidates}")
        if self.polish_iterations is not None and self.polish_iterations < 0:
            raise ConfigError(f"polish_iterations: must be >= 0 (or null), got {self.polish_iterations}")


def load_network_estimator_config(path: str | Path | None) -> NetworkEstimatorConfig:
    return NetworkEstimatorConfig() if path is None else load_dataclass(NetworkEstimatorConfig, load_yaml_mapping(path),
                                                                        str(path))


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint file, or a run folder holding ``model.pt``."""
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT_NAME
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no checkpoint (give a .pt file or a run folder with {CHECKPOINT_NAME})")
    return path


class NetworkEstimator(PerViewEstimator):
    """Estimates from a ``SelfSRPE`` network (``sampler``: "fast" few-step DDIM, or "full" DDPM)."""

    def __init__(self, model: SelfSRPE, sampler: str = "fast", seed: int = 0, name: str = "self-srpe",
                 checkpoint: str | Path | None = None, dense_posed_shape: bool = True):
        if sampler not in ("fast", "full"):
            raise ValueError(f"unknown sampler {sampler!r}; accepted: fast, full")
        self.model = model.eval()
        #: posing the prior: report the dataset's whole prior as ``posed_shape`` (the box steps and a
        #: grasp planner then see every point of it), not the batch's ``prior_points`` subsample
        self.dense_posed_shape = bool(dense_posed_shape)
        self.sampler, self.name, self.seed = sampler, name, int(seed)
        item_seed_sequence(self.seed)  # a bad seed fails here, not at the first view
        self.checkpoint = None if checkpoint is None else Path(checkpoint)
        self._polisher = None  # the IcpEstimator of polish_iterations, built on first use

    @staticmethod
    def from_checkpoint(path: str | Path, sampler: str = "fast", seed: int = 0, upright_weight: float | None = None,
                        refinement_steps: int | None = None, pose_shape: str | None = None,
                        shape_weight: float | None = None,
                        refinement_learning_rate: float | None = None,
                        polish_iterations: int | None = None,
                        refinement_distinct_poses: bool | None = None,
                        refinement_yaw_candidates: int | None = None,
                        refinement_half_turn_restarts: bool | None = None,
                        ray_alignment: bool | None = None,
                        table_contact: bool | None = None,
                        silhouette_width: tuple[str, ...] | None = None,
                        lid_angle: bool | None = None,
                        level_upright_deg: float | None = None,
                        fast_steps: int | None = None,
                        dense_posed_shape: bool = True) -> "NetworkEstimator":
        """A checkpoint's network; the keyword settings (not None) replace the checkpoint's."""
        checkpoint = resolve_checkpoint(path)
        model, _ = load_checkpoint(checkpoint)
        cfg = model.config
        if upright_weight is not None:
            cfg = dataclasses.replace(cfg, score=dataclasses.replace(cfg.score, upright_weight=float(upright_weight)))
        if shape_weight is not None:
            cfg = dataclasses.replace(cfg, score=dataclasses.replace(cfg.score, shape_weight=float(shape_weight)))
        if refinement_steps is not None:
            cfg = dataclasses.replace(cfg, refinement=dataclasses.replace(cfg.refinement, steps=int(refinement_steps)))
        if refinement_learning_rate is not None:
            cfg = dataclasses.replace(cfg, refinement=dataclasses.replace(
                cfg.refinement, learning_rate=float(refinement_learning_rate)))
        if pose_shape is not None:
            cfg = dataclasses.replace(cfg, pose_shape=pose_shape)
        if polish_iterations is not None:
            cfg = dataclasses.replace(cfg, polish_iterations=int(polish_iterations))
        if refinement_distinct_poses is not None:
            cfg = dataclasses.replace(cfg, refinement=dataclasses.replace(
                cfg.refinement, distinct_poses=bool(refinement_distinct_poses)))
        if refinement_yaw_candidates is not None:
            cfg = dataclasses.replace(cfg, refinement=dataclasses.replace(
                cfg.refinement, yaw_candidates=int(refinement_yaw_candidates)))
        if refinement_half_turn_restarts is not None:
            cfg = dataclasses.replace(cfg, refinement=dataclasses.replace(
                cfg.refinement, half_turn_restarts=bool(refinement_half_turn_restarts)))
        if ray_alignment is not None:
            cfg = dataclasses.replace(cfg, ray_alignment=bool(ray_alignment))
        if table_contact is not None:
            cfg = dataclasses.replace(cfg, table_contact=bool(table_contact))
        if silhouette_width is not None:
            cfg = dataclasses.replace(cfg, silhouette_width=tuple(silhouette_width))  # validated by ModelConfig
        if lid_angle is not None:
            cfg = dataclasses.replace(cfg, lid_angle=bool(lid_angle))
        if level_upright_deg is not None:
            cfg = dataclasses.replace(cfg, level_upright_deg=float(level_upright_deg))  # validated by ModelConfig
        if fast_steps is not None:
            cfg = dataclasses.replace(cfg, fast_steps=int(fast_steps))  # validated by ModelConfig
        model.config = cfg
        name = checkpoint.stem if checkpoint.name != CHECKPOINT_NAME else (checkpoint.parent.name or checkpoint.stem)
        return NetworkEstimator(model, sampler, seed, name=f"self-srpe:{name}:{sampler}", checkpoint=checkpoint,
                                dense_posed_shape=dense_posed_shape)

    def configuration(self) -> dict:
        """The checkpoint (path and sha256 of its bytes), the sampler, the phase and the ModelConfig."""
        out = {"checkpoint": None, "checkpoint_sha256": None}
        if self.checkpoint is not None:
            out = {"checkpoint": str(self.checkpoint),
                   "checkpoint_sha256": hashlib.sha256(self.checkpoint.read_bytes()).hexdigest()}
        return {**out, "sampler": self.sampler, "phase": self.model.phase, "dense_posed_shape": self.dense_posed_shape,
                "model": as_plain_dict(self.model.config)}

    def view_generators(self, scene_index: int, view_index: int) -> tuple[np.random.Generator, torch.Generator]:
        """The view's numpy Generator (subsampling) and CPU torch Generator (sampling, diffusion)."""
        return item_generators(self.seed, scene_index, view_index)

    def estimate_view(self, view: ViewObservation, priors: dict[str, np.ndarray], scene_index: int,
                      view_index: int) -> list[InstanceEstimate]:
        if len(view.instance_ids) == 0:
            return []
        rng, generator = self.view_generators(scene_index, view_index)
        batch, categories = view_batch(view, priors, self.model.config.observed_points,
                                       self.model.config.prior_points, rng, f"scene {scene_index} view {view_index}",
                                       colour_channels=self.model.config.encoder.colour_channels)
        k = len(categories)
        up = up_in_camera(torch.as_tensor(view.camera_to_world, dtype=batch.points.dtype)).expand(k, 3)
        result = self.model.estimate(batch, self.sampler, generator=generator, up=up)
        fitted = result.shape if result.posed_shape is None else result.posed_shape
        rotation, translation, scale = result.rotation, result.translation, result.scale
        if self.model.config.polish_iterations > 0 or self.model.config.ray_alignment:
            # posing the prior: polish the dataset's whole prior (the batch holds a subsample of it)
            shapes = [priors[c] for c in categories] if result.posed_shape is not None else list(fitted.numpy())
            translation, scale = self._polish(view, shapes, result.posed_shape is not None, categories, rotation,
                                              translation, scale)
        posed = pose_shapes(fitted, rotation[:, None], translation[:, None], scale[:, None])
        gap = chamfer_squared(posed, batch.points, batch.mask)[:, 0]
        count = fitted.shape[1] + batch.mask.sum(1)
        rms = (gap / count).sqrt()
        out = []
        dense = self._dense_shapes(result.shape, batch.priors, priors, categories)
        for i in range(k):
            shape = dense[i]
            if result.posed_shape is None:
                box_shape = shape
            elif self.dense_posed_shape:
                box_shape = np.array(priors[categories[i]], dtype=np.float32)  # a copy: not the dataset's array
            else:
                box_shape = result.posed_shape[i].numpy()
            extent = box_shape.max(0) - box_shape.min(0)
            size = extent / max(float(np.linalg.norm(extent)), 1e-9)
            s_i = float(scale[i])
            out.append(InstanceEstimate(instance_id=int(view.instance_ids[i]), category=categories[i],
                                        rotation=rotation[i].numpy(), translation=translation[i].numpy(),
                                        scale=s_i, size=size, shape=shape,
                                        score=float(np.exp(-float(rms[i]) / (0.05 * max(s_i, 1e-6)))),
                                        posed_shape=None if result.posed_shape is None else box_shape))
        return fit_boxes_to_view(out, view, self.model.config.table_contact, self.model.config.silhouette_width,
                                 self.model.config.lid_angle, self.model.config.level_upright_deg)

    def _dense_shapes(self, shapes: torch.Tensor, batch_priors: torch.Tensor, priors: dict[str, np.ndarray],
                      categories: list[str]) -> list[np.ndarray]:
        """The reconstructions to report: as sampled in the positions space; in the deformation space,
        the dataset's whole prior moved by the sampled deformation (``ShapeSpace.carry``), so the shape
        is as dense as the prior it is compared with."""
        space = self.model.shape_space
        if not space.anchored:
            return list(shapes.numpy())
        anchors = space.sample_anchors(batch_priors, shapes.shape[1])
        return [space.carry(shapes[i:i + 1], anchors[i:i + 1],
                            torch.as_tensor(priors[c], dtype=shapes.dtype)[None])[0].numpy()
                for i, c in enumerate(categories)]

    def _polish(self, view: ViewObservation, shapes: list[np.ndarray], cached: bool, categories: list[str],
                rotation: torch.Tensor, translation: torch.Tensor, scale: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """(K, 3) translations and (K,) scales refit by rotation-locked fine ICP of each posed shape
        (``shapes``: K arrays (M_i, 3), NOCS frame; ``cached``: they are the category priors, whose
        preparation is kept) on the instance's whole cloud, with the view's depth image for
        occlusion (``IcpEstimator.polish``), then (``ray_alignment``) moved along their camera rays;
        the rotations stay the network's."""
        if self._polisher is None:
            self._polisher = IcpEstimator(workers=1)
        context = DepthContext(np.asarray(view.depth, np.float64), np.asarray(view.intrinsics, np.float64))
        t_out, s_out = translation.clone(), scale.clone()
        for i, category in enumerate(categories):
            shape = {category: np.asarray(shapes[i], dtype=np.float64)}
            r = self._polisher.polish(view.points[i], view.normals[i], category, shape, rotation[i].numpy()[None],
                                      translation[i].numpy()[None], scale[i].numpy()[None], context,
                                      iterations=self.model.config.polish_iterations, lock_rotation=True,
                                      cache=cached, ray_alignment=self.model.config.ray_alignment)
            t_out[i] = torch.as_tensor(r.translation, dtype=t_out.dtype)
            s_out[i] = float(r.scale)
        return t_out, s_out
