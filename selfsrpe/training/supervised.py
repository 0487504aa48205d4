"""The supervised reference — the ONE training module that reads ground truth.

``selfsrpe train --supervised`` trains the same network with the same recipe, and adds each
observed instance's true pose (R, t, s) and true canonical shape (the asset's dense points) as
labels: the observed slots then get the render_pose regression and the diffusion target a
self-supervised run cannot have. It exists to measure the gap between self-supervision and
supervision on the same scenes; the self-supervised path never imports it (tests read the import graph).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Sequence

import numpy as np

from simgen.dataset.formats_truth import open_ground_truth
from simgen.dataset.ground_truth_reader import GroundTruthReader
from selfsrpe.data.batching import resample_points
from selfsrpe.training.observed import InstanceKey


class GroundTruthLabels:
    """Labels of the observed instances of the training datasets, in the order given to ``train``."""

    def __init__(self, roots: Sequence[str | Path], data_format: str | None = None, import_seed: int | None = None):
        """``data_format``/``import_seed`` as for ``ObservedPool`` (the two must agree on the frames)."""
        self.readers: list[GroundTruthReader] = [open_ground_truth(r, data_format, seed=import_seed) for r in roots]

    @lru_cache(maxsize=4096)
    def _view(self, dataset: int, scene: int, view: int) -> dict:
        return {g.instance_id: g for g in self.readers[dataset].view(scene, view)}

    def label(self, key: InstanceKey, shape_points: int, rng: np.random.Generator):
        gt = self._view(key.dataset, key.scene, key.view)[key.instance_id]
        shape = self.readers[key.dataset].asset(gt.asset_id).dense_points
        return (np.asarray(gt.rotation, np.float64), np.asarray(gt.translation, np.float64), float(gt.scale),
                resample_points(np.asarray(shape, np.float64), shape_points, rng))
