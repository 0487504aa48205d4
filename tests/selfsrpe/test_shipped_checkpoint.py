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


def test_polish_refits_scale_and_translation_and_keeps_the_networks_rotation(clean_dataset, tmp_path):
    import pytest

    from selfsrpe.estimators.network import NetworkEstimator, NetworkEstimatorConfig
    from simgen.config import ConfigError

    reader = ObservationReader(clean_dataset)
    scene = reader.scene(reader.indices[0])
    plain = NetworkEstimator.from_checkpoint(SHIPPED, polish_iterations=0).estimate(scene, reader.priors())
    config = tmp_path / "polish.yaml"
    config.write_text("polish_iterations: 20\n")
    polished_estimator = make_estimator(str(SHIPPED), config=config)
    assert polished_estimator.model.config.polish_iterations == 20
    polished = polished_estimator.estimate(scene, reader.priors())
    moved = 0
    for a, b in zip((e for v in plain for e in v), (e for v in polished for e in v)):
        assert a.instance_id == b.instance_id
        np.testing.assert_array_equal(a.rotation, b.rotation)
        assert np.isfinite(b.translation).all() and 0.01 < b.scale < 2.0 and 0.0 <= b.score <= 1.0
        moved += not (np.allclose(a.translation, b.translation) and np.isclose(a.scale, b.scale))
    assert moved > 0
    with pytest.raises(ConfigError, match="polish_iterations"):
        NetworkEstimatorConfig(polish_iterations=-1)
    from selfsrpe.model.config import ModelConfig
    with pytest.raises(ConfigError, match="polish_iterations"):
        ModelConfig(polish_iterations=-1)
    # the refinement's starts are overridable per evaluation, like the other inference settings
    starts = tmp_path / "starts.yaml"
    starts.write_text("refinement_distinct_poses: false\nrefinement_yaw_candidates: 0\n")
    refinement = make_estimator(str(SHIPPED), config=starts).model.config.refinement
    assert (refinement.distinct_poses, refinement.yaw_candidates) == (False, 0)
    assert not make_estimator(str(SHIPPED)).model.config.refinement.half_turn_restarts
    half_turns = tmp_path / "half_turns.yaml"
    half_turns.write_text("refinement_half_turn_restarts: true\n")
    assert make_estimator(str(SHIPPED), config=half_turns).model.config.refinement.half_turn_restarts
    assert make_estimator(str(SHIPPED)).dense_posed_shape  # the default since 2026-12-25
    sparse = tmp_path / "sparse.yaml"
    sparse.write_text("dense_posed_shape: false\n")
    assert not make_estimator(str(SHIPPED), config=sparse).dense_posed_shape
    with pytest.raises(ConfigError, match="refinement_yaw_candidates"):
        NetworkEstimatorConfig(refinement_yaw_candidates=-2)
    # the shipped model aligns its translations along the rays; a config turns that off
    assert make_estimator(str(SHIPPED)).model.config.ray_alignment
    off = tmp_path / "no_ray_alignment.yaml"
    off.write_text("ray_alignment: false\n")
    assert not make_estimator(str(SHIPPED), config=off).model.config.ray_alignment
    # ... and so do the table contact and the silhouette width of bottles and cans
    shipped = make_estimator(str(SHIPPED)).model.config
    assert shipped.table_contact and shipped.silhouette_width == ("bottle", "can")
    boxes_off = tmp_path / "no_box_steps.yaml"
    boxes_off.write_text("table_contact: false\nsilhouette_width: []\n")
    plain = make_estimator(str(SHIPPED), config=boxes_off).model.config
    assert not plain.table_contact and plain.silhouette_width == ()
    # the DDIM steps: a config sets them, ModelConfig checks them
    steps = tmp_path / "steps.yaml"
    steps.write_text("fast_steps: 7\n")
    assert make_estimator(str(SHIPPED), config=steps).model.config.fast_steps == 7
    steps.write_text("fast_steps: 101\n")
    with pytest.raises(ConfigError, match="fast_steps"):
        make_estimator(str(SHIPPED), config=steps)


def test_probe_decoder_shows_the_shipped_base_network_denoising(clean_dataset):
    """scripts/probe_decoder.py on the shipped checkpoint: the base network's one-step x0 estimate
    beats the noisy input at t = 70 (an untrained eps-network, predicting about zero, gives the noisy
    input back), and the report carries every column. (In the deformation space the noise is scaled
    by deformation_scale, so at mid timesteps the noisy input is already within 5 % of the target.)"""
    import importlib.util

    spec = importlib.util.spec_from_file_location("probe_decoder", SHIPPED.parents[1] / "scripts" / "probe_decoder.py")
    probe_decoder = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(probe_decoder)
    report = probe_decoder.probe(SHIPPED, clean_dataset, shapes=1, stretch=(0.8, 1.25), seed=0)
    assert set(report["one_step"]) == set(report["noisy"]) == {str(t) for t in probe_decoder.TIMESTEPS}
    assert report["one_step"]["70"] < 0.6 * report["noisy"]["70"], report
    assert report["ddim"] > 0 and report["prior"] > 0
