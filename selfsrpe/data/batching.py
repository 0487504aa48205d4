"""Instances as network batches: what the estimator and a trainer feed to ``SelfSRPE``.

``InstanceBatch`` stacks K instances with padding masks; ``view_batch`` builds one from a
view's observations (partial clouds, normals, categories, and the points' colours for a model
with ``encoder.colour_channels`` = 3) and the category priors — inputs a trainer may read; no
ground truth is involved. Randomness (which points are kept) comes only
from the numpy Generator passed in.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np
import torch

from selfsrpe.data.clouds import distinct_point_indices
from simgen.dataset.observation_reader import ViewObservation


@dataclasses.dataclass
class InstanceBatch:
    """K instances, padded: points (K, N, 3) m camera frame, normals (K, N, 3), mask (K, N), priors
    (K, Nr, 3) NOCS frame, and optional colours (K, N, E) (for ``encoder.colour_channels`` = E)."""

    points: torch.Tensor
    normals: torch.Tensor
    mask: torch.Tensor
    priors: torch.Tensor
    colours: torch.Tensor | None = None

    def __post_init__(self) -> None:
        k, n, _ = self.points.shape
        if self.normals.shape != self.points.shape or self.mask.shape != (k, n) or self.priors.shape[0] != k:
            raise ValueError(f"inconsistent batch shapes: points {tuple(self.points.shape)}, normals "
                             f"{tuple(self.normals.shape)}, mask {tuple(self.mask.shape)}, priors {tuple(self.priors.shape)}")
        if self.colours is not None and self.colours.shape[:2] != (k, n):
            raise ValueError(f"colours {tuple(self.colours.shape)} do not match points {tuple(self.points.shape)}")
        if k and not bool(self.mask.any(1).all()):
            empty = torch.nonzero(~self.mask.any(1)).flatten().tolist()
            raise ValueError(f"instances {empty} have no valid point")

    @staticmethod
    def from_clouds(clouds: Sequence[np.ndarray], normals: Sequence[np.ndarray], priors: Sequence[np.ndarray],
                    num_points: int, rng: np.random.Generator, colours: Sequence[np.ndarray] | None = None
                    ) -> "InstanceBatch":
        """Stack variable-size clouds: more than ``num_points`` are subsampled (without replacement,
        from ``rng``), fewer are padded (mask False). ``colours``: optional (n_i, E) per cloud.

        Each cloud's points count once (``selfsrpe.data.clouds.distinct_point_indices``, as in
        ICP): repeats of a cloud drawn with replacement, and non-finite rows, are dropped first, so
        they bias neither the centroid and RMS radius that normalise the cloud nor its features.
        """
        k = len(clouds)
        points = np.zeros((k, num_points, 3), np.float32)
        normal = np.zeros((k, num_points, 3), np.float32)
        mask = np.zeros((k, num_points), bool)
        colour = None if colours is None else np.zeros((k, num_points, np.shape(colours[0])[1]), np.float32)
        for i, (cloud, nrm) in enumerate(zip(clouds, normals)):
            cloud, nrm = np.asarray(cloud).reshape(-1, 3), np.asarray(nrm).reshape(-1, 3)
            distinct = distinct_point_indices(cloud)
            if len(distinct) == 0:
                raise ValueError(f"instance {i}: empty cloud (no finite point among {len(cloud)})")
            pick = distinct[rng.choice(len(distinct), num_points, replace=False)] if len(distinct) > num_points \
                else distinct
            points[i, :len(pick)], normal[i, :len(pick)], mask[i, :len(pick)] = cloud[pick], nrm[pick], True
            if colour is not None:
                colour[i, :len(pick)] = np.asarray(colours[i])[pick]
        return InstanceBatch(torch.from_numpy(points), torch.from_numpy(normal), torch.from_numpy(mask),
                             torch.as_tensor(np.stack(priors), dtype=torch.float32),
                             None if colour is None else torch.from_numpy(colour))


#: Colour channels a simgen dataset gives each point (``view_{v}/point_rgb``: sRGB).
POINT_COLOUR_CHANNELS = 3


def point_colours(point_rgb: np.ndarray | None, colour_channels: int, where: str) -> np.ndarray | None:
    """(K, N0, 3) float32 colours in [0, 1] (``point_rgb / 255``) for a model with ``colour_channels``
    (None when it takes none); ValueError naming ``where`` when the model and the data disagree."""
    if colour_channels == 0:
        return None
    if colour_channels != POINT_COLOUR_CHANNELS:
        raise ValueError(f"{where}: the model takes {colour_channels} colour channels (encoder.colour_channels), "
                         f"simgen point colours have {POINT_COLOUR_CHANNELS} (RGB)")
    if point_rgb is None:
        raise ValueError(f"{where}: the model takes RGB point colours (encoder.colour_channels = 3) but the data "
                         f"have none (no view_{{v}}/point_rgb); generate the dataset with appearance.enabled: true "
                         f"in its recipe, or use a model with encoder.colour_channels = 0")
    return np.asarray(point_rgb, np.float32) / 255.0


def view_batch(view: ViewObservation, priors: dict[str, np.ndarray], observed_points: int, prior_points: int,
               rng: np.random.Generator, where: str = "view", colour_channels: int = 0
               ) -> tuple[InstanceBatch, list[str]]:
    """All observed instances of a view as one padded batch (and their categories).

    Each cloud's distinct points (a cloud drawn with replacement repeats some, which would bias
    the centroid and radius that normalise it) are subsampled to ``observed_points`` (or padded, if
    fewer); priors are resampled to ``prior_points``. ``colour_channels`` = 3 adds each point's
    colour (``view.point_rgb / 255``, taken with the same indices); a view without colours is then
    an error. The draws from ``rng`` are the same with or without colours.
    """
    categories = [str(c) for c in view.categories]
    missing = sorted(set(categories) - set(priors))
    if missing:
        raise KeyError(f"{where}: no prior for categories {missing}")
    for i in range(len(categories)):
        if len(view.points[i]) == 0 or not (np.isfinite(view.points[i]).all() and np.isfinite(view.normals[i]).all()):
            raise ValueError(f"{where}: instance {view.instance_ids[i]} has no points or non-finite ones")
    colours = point_colours(view.point_rgb, colour_channels, where)
    clouds, normals = list(view.points), list(view.normals)
    prior_sets = [resample_points(priors[c], prior_points, rng) for c in categories]
    return InstanceBatch.from_clouds(clouds, normals, prior_sets, observed_points, rng,
                                     None if colours is None else list(colours)), categories


def resample_points(points: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """Exactly ``count`` rows of (N, 3) ``points`` (a prior): a random subset without replacement,
    or all of them plus random repeats when N < count."""
    if len(points) >= count:
        return points[rng.choice(len(points), count, replace=False)]
    return points[np.concatenate([np.arange(len(points)), rng.choice(len(points), count - len(points))])]
