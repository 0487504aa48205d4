"""The whole Self-SRPE network: encoder, latent, pose/scale hypotheses, diffusion shape decoder.

Inputs are batched over the K observed instances of a scene (or of a training batch) with
padding masks, so one forward pass handles every instance whatever its point count:

- ``InstanceBatch`` (``selfsrpe.data.batching``) ``.points`` (K, N, 3): partial clouds, camera frame, metres; ``normals`` (K, N, 3)
  unit normals; ``mask`` (K, N) bool; ``priors`` (K, Nr, 3): category priors, NOCS frame.

Each cloud is normalised by its centroid c and RMS radius e (``normalise_clouds``) before the
encoder, so the features are invariant to translation and scale and one radius schedule fits
every category. The pose head predicts rotations directly and translations / scales relative to
(c, e); the reconstructed shape is in the NOCS frame; selection poses it by every hypothesis pair
and keeps the pair closest to the observed cloud (Eq. 12-14).

Training phases (Alg. 1): in ``pretrain`` the ε-network sees x_t and the prior only; after
``start_refinement()`` it is wrapped by the ControlNet-style ``RefinedDenoiser`` conditioned on
the latent f = MLP([max-pool F_4, mean of the prior features after the last stage]).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import torch
from torch import nn

from selfsrpe.data.batching import InstanceBatch
from selfsrpe.diffusion.sampler import initial_points, sample_ddim, sample_ddpm
from selfsrpe.diffusion.schedule import VarianceSchedule
from selfsrpe.diffusion.shape_space import ShapeSpace
from selfsrpe.model.config import ModelConfig
from selfsrpe.model.denoiser import Denoiser, RefinedDenoiser
from selfsrpe.model.embedding import masked_max, shared_mlp
from selfsrpe.model.hypotheses import Selection, pose_shapes, score_pairs, selection_from_scores
from selfsrpe.model.pose_refinement import half_turn_restart, refine_poses, refinement_starts
from selfsrpe.model.pose_score import visible_score
from selfsrpe.model.point_ops import farthest_point_sample, gather_points
from selfsrpe.model.pose_heads import PoseHypothesisHead, ScaleHypothesisHead
from selfsrpe.model.sampling import kept_mask
from selfsrpe.model.transformer import EncoderOutput, PriorAwarePyramidTransformer
from selfsrpe.randomness import require_generator


def normalise_clouds(points: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(K, N, 3) clouds -> centred clouds divided by their RMS radius, centroids (K, 3), radii (K,)."""
    w = mask.to(points.dtype)[..., None]
    centroid = (points * w).sum(1) / w.sum(1).clamp_min(1.0)
    centred = (points - centroid[:, None]) * w
    extent = (centred.pow(2).sum(-1).sum(1) / w.sum((1, 2)).clamp_min(1.0)).sqrt().clamp_min(1e-6)
    return centred / extent[:, None, None], centroid, extent


@dataclasses.dataclass
class Hypotheses:
    """Per instance and group element: rotations (K, G, 3, 3), translations (K, G, 3) m, scales (K, G) m."""

    rotations: torch.Tensor
    translations: torch.Tensor
    scales: torch.Tensor


@dataclasses.dataclass
class Estimate:
    """The network's answer per instance: the canonical shape (K, M, 3) and the selected hypotheses."""

    shape: torch.Tensor
    selection: Selection
    posed_shape: torch.Tensor | None = None  # (K, M', 3) the shape the pose was fitted with (its extents: the box)

    @property
    def rotation(self) -> torch.Tensor:
        """(K, 3, 3) NOCS -> camera."""
        return self.selection.rotation

    @property
    def translation(self) -> torch.Tensor:
        """(K, 3) metres, camera frame."""
        return self.selection.translation

    @property
    def scale(self) -> torch.Tensor:
        """(K,) bounding-box diagonal, metres."""
        return self.selection.scale


class SelfSRPE(nn.Module):
    """Encoder + latent + pose/scale heads + ε-network (+ control branch once refining)."""

    def __init__(self, config: ModelConfig = ModelConfig()):
        super().__init__()
        self.config = config
        enc, c = config.encoder, config.encoder.channels
        self.encoder = PriorAwarePyramidTransformer(enc, config.ablation)
        self.pose_head = PoseHypothesisHead(c, enc.head_channels)
        self.scale_head = ScaleHypothesisHead(c, enc.head_channels, enc.head_channels)
        self.latent = shared_mlp([2 * c, enc.latent_channels, enc.latent_channels], final_activation=False)
        self.denoiser = Denoiser(config.denoiser, config.ablation)
        self.refined: RefinedDenoiser | None = None
        self.schedule = VarianceSchedule(config.diffusion)

    @classmethod
    def initialised(cls, config: ModelConfig, seed: int) -> "SelfSRPE":
        """A new network whose initial weights follow from ``seed`` alone.

        ``torch.nn`` layers draw their initial weights from torch's global generator; here they
        are drawn on a forked one seeded with ``seed``, so the weights are reproducible and the
        caller's global random state is left as it was.
        """
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            return cls(config)

    @property
    def shape_space(self) -> ShapeSpace:
        """What the shape diffusion diffuses (the ε-network's own ``space``, from ``config.denoiser``)."""
        return self.denoiser.space

    @property
    def phase(self) -> str:
        return "pretrain" if self.refined is None else "refine"

    def start_refinement(self) -> None:
        """Lock the pretrained ε-network behind a zero-initialised control branch (Sec. 3.5)."""
        if self.refined is not None:
            raise RuntimeError("refinement already started")
        self.refined = RefinedDenoiser(self.denoiser, self.config.encoder.latent_channels, self.config.ablation)

    def encode(self, batch: InstanceBatch, generator: torch.Generator | None = None
               ) -> tuple[EncoderOutput, torch.Tensor, torch.Tensor]:
        """The pyramid's output for the batch, plus the clouds' centroids (K, 3) and RMS radii (K,).

        ``generator`` feeds the ``random`` sampling ablation, which raises without one; the other
        sampling modes draw nothing.
        """
        xyz, centroid, extent = normalise_clouds(batch.points, batch.mask)
        return self.encoder(xyz, batch.normals, batch.mask, batch.priors, generator, batch.colours), centroid, extent

    def latent_code(self, encoded: EncoderOutput) -> torch.Tensor:
        """The shape/observation latent f (K, latent_channels) from F_4 and the final prior features."""
        last = encoded.stages[-1]
        pooled = masked_max(last.features, last.mask[..., None], dim=1)
        latent = self.latent(torch.cat([pooled, last.prior_features.mean(1)], -1))
        if not self.config.ablation.latent_condition:  # ablation: the condition carries nothing
            return torch.zeros_like(latent)
        return latent

    def hypotheses(self, encoded: EncoderOutput, centroid: torch.Tensor, extent: torch.Tensor) -> Hypotheses:
        """One (R, t, s) per group element from the last stage's group and invariant features."""
        last = encoded.stages[-1]
        pose = self.pose_head(last.group_features, last.mask, centroid, extent)
        scales = self.scale_head(last.features, last.mask, pose.pose_features, extent)
        return Hypotheses(rotations=pose.rotations, translations=pose.translations, scales=scales)

    def epsilon(self, x_t: torch.Tensor, t: torch.Tensor, priors: torch.Tensor,
                latent: torch.Tensor | None = None, anchors: torch.Tensor | None = None) -> torch.Tensor:
        """eps_theta(x_t, [f,] P_r, t): the pretrained network before refinement, the refined one after.

        After ``start_refinement()`` the latent is required (the pretrained network stays reachable
        as ``self.denoiser``); before it, passing one is an error, since nothing reads it.
        ``anchors`` (B, N, 3): the points' anchors, required in the deformation shape space
        (``self.shape_space``) and refused in the positions space. x_t is in positions either way.
        """
        if self.refined is None:
            if latent is not None:
                raise ValueError("a latent was given but refinement has not started (call start_refinement())")
            return self.denoiser(x_t, priors, t, anchors)
        if latent is None:
            raise ValueError("refinement started: pass the latent f (model.latent_code(encoded)); "
                             "model.denoiser is the pretrained network (locked unless trainable_copy is off)")
        return self.refined(x_t, priors, t, latent, anchors)

    def noise_prediction(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor, priors: torch.Tensor,
                         latent: torch.Tensor | None = None) -> torch.Tensor:
        """The predicted noise of the targets x0 (B, M, 3, NOCS) diffused to timesteps t (B,) with
        ``noise`` (B, M, 3), in this network's shape space (the ε-loss compares it with ``noise``)."""
        space = self.shape_space
        anchors = space.target_anchors(x0, priors)
        z_t = self.schedule.q_sample(space.to_z(x0, anchors), t, noise)
        return self.epsilon(space.to_x(z_t, anchors), t, priors, latent, anchors)

    @torch.no_grad()
    def reconstruct(self, priors: torch.Tensor, latent: torch.Tensor | None = None, sampler: str = "fast", *,
                    generator: torch.Generator) -> torch.Tensor:
        """(K, M, 3) canonical shapes (NOCS frame) by reverse diffusion with the priors held fixed.

        ``sampler``: "full" (the T-step DDPM of Alg. 2) or "fast" (DDIM, ``config.fast_steps``).
        ``generator`` (required) draws x_T and, for "full", every step's noise.
        """
        return self.sample_shapes(lambda x, t, a: self.epsilon(x, t, priors, latent, a), priors, sampler,
                                  generator=generator)

    @torch.no_grad()
    def sample_shapes(self, network: Callable[[torch.Tensor, torch.Tensor, torch.Tensor | None], torch.Tensor],
                      priors: torch.Tensor, sampler: str = "fast", *, generator: torch.Generator) -> torch.Tensor:
        """``reconstruct`` with any ε-network ``network(x_t, t, anchors)`` (positions x_t (K, M, 3),
        timesteps (K,), anchors (K, M, 3) or None) in this model's shape space; the decoder probe
        passes the base network of a refined model through it."""
        if sampler not in ("full", "fast"):
            raise ValueError(f"unknown sampler {sampler!r}; accepted: full, fast")
        require_generator(generator, "SelfSRPE.sample_shapes")
        space = self.shape_space
        if space.anchored:  # deformations of the prior's own points, from "no deformation" noised to T
            anchors = space.sample_anchors(priors, self.config.shape_points)
            z_T = space.start(self.schedule, anchors, generator)
        else:
            anchors = None
            z_T = initial_points(self.schedule, priors, self.config.shape_points, "prior", generator)
        eps_fn = lambda z, t: network(space.to_x(z, anchors), t, anchors)  # noqa: E731
        if sampler == "full":
            z_0 = sample_ddpm(self.schedule, eps_fn, z_T, generator)
        else:
            z_0 = sample_ddim(self.schedule, eps_fn, z_T, self.config.fast_steps, generator=generator)
        return space.to_x(z_0, anchors)

    @torch.no_grad()
    def estimate(self, batch: InstanceBatch, sampler: str = "fast", *, generator: torch.Generator,
                 up: torch.Tensor | None = None) -> Estimate:
        """Alg. 2: reconstruct the canonical shapes, then pick each instance's best (pose, scale) pair.

        ``generator`` (required) is the only source of randomness: the same batch and generator
        state give the same estimate. ``up`` (K, 3): the world's up axis in the camera frame, read
        by the upright term of ``config.score`` (ignored when that term is off).
        """
        require_generator(generator, "SelfSRPE.estimate")
        encoded, centroid, extent = self.encode(batch, generator)
        hyp = self.hypotheses(encoded, centroid, extent)
        latent = self.latent_code(encoded) if self.refined is not None else None
        shapes = self.reconstruct(batch.priors, latent, sampler, generator=generator)
        pose_shape = shapes if self.config.pose_shape == "reconstruction" else batch.priors
        scored_shapes, observed, observed_mask = pose_shape, batch.points, batch.mask
        if self.config.selection_points:
            n = self.config.selection_points
            scored_shapes = gather_points(pose_shape, farthest_point_sample(pose_shape, min(n, pose_shape.shape[1])))
            keep = farthest_point_sample(batch.points, min(n, batch.points.shape[1]), batch.mask)
            observed, observed_mask = gather_points(batch.points, keep), kept_mask(batch.mask, keep)
        # select_hypotheses, with the pair scores kept for the refinement's starts
        dist, pose_idx, scale_idx = score_pairs(scored_shapes, hyp.rotations, hyp.translations, hyp.scales,
                                                observed, observed_mask, self.config.pairing, self.config.score, up)
        selection = selection_from_scores(dist, pose_idx, scale_idx, hyp.rotations, hyp.translations, hyp.scales)
        refinement = self.config.refinement
        if refinement.steps > 0 and self.config.score.kind == "visible":
            def score_candidates(R, t, s):
                posed = pose_shapes(scored_shapes, R, t, s)
                return visible_score(posed, s, observed, observed_mask, self.config.score, R, up)

            R0, t0, s0 = refinement_starts(dist, pose_idx, scale_idx, hyp.rotations, hyp.translations, hyp.scales,
                                           refinement, score_candidates)
            # refined on every point (the subsets above only rank the 3600 pairs)
            R, t, s, d = refine_poses(pose_shape, R0, t0, s0, batch.points, batch.mask, self.config.score, up,
                                      refinement)
            if refinement.half_turn_restarts:
                R, t, s, d = half_turn_restart(pose_shape, R, t, s, batch.points, batch.mask, self.config.score, up,
                                               refinement)
            selection = dataclasses.replace(selection, rotation=R, translation=t, scale=s, distance=d)
        return Estimate(shape=shapes, selection=selection, posed_shape=pose_shape)
