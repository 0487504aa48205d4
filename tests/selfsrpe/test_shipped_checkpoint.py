"""The shipped model (checkpoints/) loads on the CPU and estimates a generated scene."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from selfsrpe.estimators.registry import make_estimator
from simgen.dataset.observation_reader import ObservationReader

SHIPPED = Path(__file__).resolve().parents[2] / "checkpoints" / "selfsrpe_tabletop.pt"


def test_shipped_checkpoint_estimates_a_scene_on_the_cpu(clean_dataset):
    assert SHIPPED.is_file(), f"{SHIPPED} is missing"
    estimator = make_estimator(str(SHIPPED))
    assert estimator.model.phase == "refine"
    assert next(estimator.model.parameters()).device == torch.device("cpu")
    reader = ObservationReader(clean_dataset)
    scene = reader.scene(reader.indices[0])
    estimates = estimator.estimate(scene, reader.priors())
    flat = [e for view in estimates for e in view]
    assert len(flat) == sum(len(v.instance_ids) for v in scene.views)
    for e in flat:
        R = np.asarray(e.rotation)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-4) and np.linalg.det(R) > 0
        assert np.isfinite(e.translation).all() and 0.01 < e.scale < 2.0 and 0.0 <= e.score <= 1.0
