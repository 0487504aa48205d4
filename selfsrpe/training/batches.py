"""One global training batch per step, drawn slot by slot so no result depends on how it is split.

Slot j of step k of phase p draws from ``item_generators(seed, p, k, j)`` alone: which observed
instance (or which self-render), which of its points, the prior's resampling, the diffusion
timestep and noise. A process of a distributed run builds only its slots (``slots[rank::world]``
of each kind), so 1 process and N processes see the same global batch.

Observed slots come first, then self-render slots. No slot reads ground truth; a ``labels``
object (``selfsrpe.training.supervised``, the supervised reference only) may attach true poses
and shapes to the observed slots.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np
import torch

from simgen import Y_SYMMETRIC_CATEGORIES
from selfsrpe.data.batching import POINT_COLOUR_CHANNELS, InstanceBatch, resample_points
from selfsrpe.model.config import ModelConfig
from selfsrpe.randomness import item_generators, item_rng
from selfsrpe.training.observed import InstanceKey, ObservedPool
from selfsrpe.training.self_render import PriorRenderer

PHASE_KEYS = {"pretrain": 0, "refine": 1}
#: Extra key of the stream from which a self-render slot borrows its anchor's point colours.
BORROWED_COLOUR_KEY = 0xC0105


class PoseLabels(Protocol):
    """Known pose and shape of an observed instance: (R (3, 3), t (3,), s, shape (M, 3) NOCS) or None."""

    def label(self, key: InstanceKey, shape_points: int, rng: np.random.Generator
              ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray] | None: ...


@dataclasses.dataclass
class StepBatch:
    """B instances: the network batch, their categories and up axes (B, 3), which are observed (B,)
    bool; the known poses where there are some (labelled (B,) bool, rotation (B, 3, 3), translation
    (B, 3) m, scale (B,) m, shape (B, M, 3) NOCS — zeros where unlabelled); per-slot diffusion
    timesteps (B,) and noise (B, M, 3); the stretched prior (B, M, 3) each slot would use as its
    shape target without a better one."""

    batch: InstanceBatch
    categories: list[str]
    up: torch.Tensor
    observed: torch.Tensor
    labelled: torch.Tensor
    rotation: torch.Tensor
    translation: torch.Tensor
    scale: torch.Tensor
    shape: torch.Tensor
    timestep: torch.Tensor
    noise: torch.Tensor
    stretched_prior: torch.Tensor
    keys: list[InstanceKey | None]

    @property
    def symmetric(self) -> torch.Tensor:
        return torch.as_tensor(np.array([c in Y_SYMMETRIC_CATEGORIES for c in self.categories], dtype=bool))


def _subsample(points: np.ndarray, normals: np.ndarray, count: int, rng: np.random.Generator):
    """At most ``count`` points in random order (so any prefix is a random subset), and their indices."""
    pick = rng.permutation(len(points))[:count]
    return points[pick], normals[pick], pick


def check_pool_colours(pool: ObservedPool, model: ModelConfig) -> None:
    """ValueError when the model takes point colours (``encoder.colour_channels``) the pool lacks."""
    channels = model.encoder.colour_channels
    if channels and channels != POINT_COLOUR_CHANNELS:
        raise ValueError(f"the model takes {channels} colour channels (encoder.colour_channels), simgen point "
                         f"colours have {POINT_COLOUR_CHANNELS} (RGB)")
    if channels and pool.without_colours:
        raise ValueError(f"the model takes RGB point colours (encoder.colour_channels = 3) but "
                         f"{', '.join(pool.without_colours)} has no point colours (no view_{{v}}/point_rgb); generate "
                         f"it with appearance.enabled: true in its recipe, or train with encoder.colour_channels: 0")


def local_slots(observed: int, rendered: int, rank: int = 0, world: int = 1) -> list[int]:
    """This process's slots of a global batch (observed slots 0..observed-1, then the renders)."""
    return list(range(observed))[rank::world] + list(range(observed, observed + rendered))[rank::world]


def build_step_batch(pool: ObservedPool, renderer: PriorRenderer, model: ModelConfig, seed: int, phase: str,
                     step: int, observed: int, slots: list[int], labels: PoseLabels | None = None) -> StepBatch:
    """The given slots of step ``step`` (see the module docstring)."""
    categories = pool.categories
    if model.encoder.colour_channels:
        check_pool_colours(pool, model)
    clouds, normals, priors, cats, ups, keys, colours = [], [], [], [], [], [], []
    is_observed, labelled, rots, trans, scales, shapes, ts, noises, stretched = [], [], [], [], [], [], [], [], []
    m = model.shape_points
    for slot in slots:
        rng, gen = item_generators(seed, PHASE_KEYS[phase], step, slot)
        if slot < observed:
            inst = pool.instances[int(rng.integers(len(pool)))]
            category = inst.category
            pts, nrm, pick = _subsample(inst.points, inst.normals, model.observed_points, rng)
            colour = None if inst.colours is None else inst.colours[pick]
            label = labels.label(inst.key, m, rng) if labels is not None else None
            up, key = inst.up, inst.key
        else:
            category = categories[int(rng.integers(len(categories)))]
            members = pool.by_category[category]
            anchor = pool.instances[int(members[rng.integers(len(members))])]
            r = renderer.render(category, anchor, model.observed_points, rng)
            pts, nrm, up, key = r.points, r.normals, anchor.up, None
            # A render of the prior has no colour of its own: it borrows colours drawn from its
            # anchor's points (its own stream, so the other draws stay as without colour), which
            # match the data's colour statistics and carry no pose.
            colour = None if anchor.colours is None else anchor.colours[
                item_rng(seed, PHASE_KEYS[phase], step, slot, BORROWED_COLOUR_KEY).integers(len(anchor.colours), size=len(pts))]
            label = (r.rotation, r.translation, r.scale, resample_points(r.shape, m, rng))
        shape_prior, _ = renderer.stretched(category, rng)
        stretched.append(resample_points(shape_prior, m, rng))
        clouds.append(pts)
        normals.append(nrm)
        colours.append(colour)
        priors.append(resample_points(pool.priors[category], model.prior_points, rng))
        cats.append(category)
        ups.append(up)
        keys.append(key)
        is_observed.append(slot < observed)
        labelled.append(label is not None)
        if label is None:
            label = (np.eye(3), np.zeros(3), 1.0, np.zeros((m, 3)))
        rots.append(label[0]), trans.append(label[1]), scales.append(label[2]), shapes.append(label[3])
        ts.append(int(torch.randint(1, model.diffusion.num_steps + 1, (1,), generator=gen)))
        noises.append(torch.randn((m, 3), generator=gen))
    batch = InstanceBatch.from_clouds(clouds, normals, priors, model.observed_points, np.random.default_rng(0),
                                      colours if model.encoder.colour_channels else None)
    f32 = torch.float32
    return StepBatch(batch=batch, categories=cats, up=torch.as_tensor(np.array(ups), dtype=f32),
                     observed=torch.as_tensor(is_observed), labelled=torch.as_tensor(labelled),
                     rotation=torch.as_tensor(np.array(rots), dtype=f32),
                     translation=torch.as_tensor(np.array(trans), dtype=f32),
                     scale=torch.as_tensor(np.array(scales), dtype=f32),
                     shape=torch.as_tensor(np.array(shapes), dtype=f32),
                     timestep=torch.as_tensor(ts, dtype=torch.long), noise=torch.stack(noises),
                     stretched_prior=torch.as_tensor(np.array(stretched), dtype=f32), keys=keys)
