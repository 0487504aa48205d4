"""The unlabeled training pool: every observed instance of one or more simgen datasets.

Reads what the self-supervision boundary allows and nothing else (``ObservationReader``, or the
NOCS / BOP importers through ``simgen.dataset.formats.open_observations``: partial clouds,
normals, categories, camera extrinsics, and the category priors); it never opens
``ground_truth/`` (nor an import's pickles, ``scene_gt.json`` poses or models), so a dataset with
its ground truth deleted trains the same.

Each instance is addressed by ``InstanceKey`` (dataset, scene, view, instance id); the pool holds
its cloud in memory (a few hundred scenes are a few tens of MB) with the view's up axis.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from tqdm import tqdm

from simgen.dataset.formats import open_observations
from selfsrpe.model.pose_score import up_in_camera


@dataclasses.dataclass(frozen=True)
class InstanceKey:
    dataset: int
    scene: int
    view: int
    instance_id: int


@dataclasses.dataclass
class ObservedInstance:
    """One observed instance: cloud (N, 3) and normals (N, 3), camera frame, metres; the world's up
    axis (3,) in the camera frame (from camera_to_world); its category; and, when its dataset has
    colour, the points' colours (N, 3) float32 in [0, 1] (``point_rgb / 255``), else None."""

    key: InstanceKey
    category: str
    points: np.ndarray
    normals: np.ndarray
    up: np.ndarray
    colours: np.ndarray | None = None


class ObservedPool:
    """All observed instances of the datasets, and the priors they share (same categories, same priors)."""

    def __init__(self, roots: Sequence[str | Path], min_points: int = 32, progress: bool = True,
                 data_format: str | None = None, import_seed: int | None = None):
        """``data_format``: native, nocs or bop for every root (each detected when None);
        ``import_seed``: the point draw's seed of imports without sidecar (default 0)."""
        if not roots:
            raise ValueError("no training data: give at least one dataset folder")
        self.roots = [Path(r) for r in roots]
        self.instances: list[ObservedInstance] = []
        self.priors: dict[str, np.ndarray] = {}
        scenes = []
        for d, root in enumerate(self.roots):
            reader = open_observations(root, data_format, seed=import_seed)
            if len(reader) == 0:
                raise ValueError(f"{root}: no observation files (is it a simgen, NOCS or BOP dataset?)")
            for category, prior in reader.priors().items():
                if category in self.priors and not np.array_equal(self.priors[category], prior):
                    raise ValueError(f"{root}: prior of {category!r} differs from the one of {self.roots[0]}; "
                                     "train on datasets that share their priors")
                self.priors[category] = prior
            scenes += [(d, reader, i) for i in reader.indices]
        for d, reader, index in tqdm(scenes, desc="reading observations", unit="scene", disable=not progress):
            for v, view in enumerate(reader.scene(index).views):
                up = up_in_camera(torch.as_tensor(view.camera_to_world, dtype=torch.float64)).numpy()
                for i, iid in enumerate(view.instance_ids):
                    pts = np.asarray(view.points[i], np.float32)
                    keep = np.isfinite(pts).all(1) & np.isfinite(view.normals[i]).all(1)
                    if len(np.unique(pts[keep], axis=0)) < min_points:
                        continue
                    rgb = getattr(view, "point_rgb", None)
                    colours = None if rgb is None else np.asarray(rgb[i], np.float32)[keep] / 255.0
                    self.instances.append(ObservedInstance(InstanceKey(d, index, v, int(iid)), str(view.categories[i]),
                                                           pts[keep], np.asarray(view.normals[i], np.float32)[keep], up,
                                                           colours))
        if not self.instances:
            raise ValueError(f"no observed instance with >= {min_points} points in {[str(r) for r in self.roots]}")
        #: Datasets (roots) whose instances carry no point colours.
        self.without_colours = sorted({str(self.roots[x.key.dataset]) for x in self.instances if x.colours is None})
        self.by_category: dict[str, np.ndarray] = {}
        for c in sorted({x.category for x in self.instances}):
            self.by_category[c] = np.array([i for i, x in enumerate(self.instances) if x.category == c])

    def __len__(self) -> int:
        return len(self.instances)

    @property
    def categories(self) -> list[str]:
        return sorted(self.by_category)
