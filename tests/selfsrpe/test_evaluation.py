"""The evaluation runner end to end on a generated dataset: the oracle is perfect, a perturbed
oracle lands in the expected buckets, the floor is worse, and the report files exist."""

import json
import shutil

import numpy as np
import pytest

from selfsrpe.cli import main
from selfsrpe.estimators.base import InstanceEstimate
from selfsrpe.estimators.centroid import CentroidEstimator
from selfsrpe.estimators.oracle import OracleEstimator
from selfsrpe.evaluation.runner import HEADLINE_KEYS, evaluate_estimator
from simgen.dataset import layout
from simgen.dataset.ground_truth_reader import GroundTruthReader
from simgen.dataset.observation_reader import ObservationReader
from simgen.transforms import rotation_about


class PerturbedOracle(OracleEstimator):
    """Ground truth turned by a known angle about the NOCS x axis and shifted by a known offset."""

    name = "perturbed-oracle"

    def __init__(self, truth, degrees: float, shift_cm: float):
        super().__init__(truth)
        self.delta = rotation_about(np.array([1.0, 0, 0]), np.radians(degrees))
        self.shift = np.array([shift_cm / 100.0, 0, 0])

    def estimate(self, scene, priors):
        out = super().estimate(scene, priors)
        return [[InstanceEstimate(e.instance_id, e.category, e.rotation @ self.delta, e.translation + self.shift,
                                  e.scale, e.size, e.shape, e.score) for e in view] for view in out]


def test_oracle_scores_perfect(clean_dataset, tmp_path):
    m = evaluate_estimator(OracleEstimator(GroundTruthReader(clean_dataset)), clean_dataset, tmp_path, progress=False).metrics
    for key in HEADLINE_KEYS:
        assert m["mean"][key] == pytest.approx(100.0), key
        for c, row in m["per_category"].items():
            assert row[key] == pytest.approx(100.0), (c, key)
    assert m["mean"]["chamfer"] == pytest.approx(0.0, abs=1e-9)


def test_perturbed_oracle_lands_in_the_expected_buckets(clean_dataset, tmp_path):
    # 7 degrees and 3 cm: fails every 5° and 2 cm threshold, passes 10°5cm and 10°10cm.
    est = PerturbedOracle(GroundTruthReader(clean_dataset), degrees=7.0, shift_cm=3.0)
    m = evaluate_estimator(est, clean_dataset, tmp_path, progress=False).metrics["mean"]
    assert m["5deg2cm"] == m["5deg5cm"] == m["10deg2cm"] == 0.0
    assert m["10deg5cm"] == pytest.approx(100.0) and m["10deg10cm"] == pytest.approx(100.0)
    assert m["iou25"] == pytest.approx(100.0)
    assert m["iou75"] < 100.0


def test_centroid_is_a_floor_and_needs_no_ground_truth(clean_dataset, tmp_path):
    obs_only = tmp_path / "obs_only"
    shutil.copytree(clean_dataset, obs_only)
    shutil.rmtree(obs_only / layout.GROUND_TRUTH)
    reader = ObservationReader(obs_only)
    est = CentroidEstimator()
    for i in reader.indices:
        scene = reader.scene(i)
        out = est.estimate(scene, reader.priors())
        assert [e.instance_id for e in out[0]] == scene.views[0].instance_ids.tolist()
    m = evaluate_estimator(est, clean_dataset, tmp_path / "report", progress=False).metrics["mean"]
    assert m["10deg10cm"] < 50.0


def test_cli_writes_the_report(clean_dataset, tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["evaluate", "--data", str(clean_dataset), "--estimator", "centroid", "--out", str(out),
                 "--overlays", "1"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(HEADLINE_KEYS) | {"chamfer"} <= set(metrics["mean"])
    assert set(metrics["per_category"]) <= {"bottle", "bowl", "camera", "can", "laptop", "mug"}
    for name in ("metrics.md", "map_curves.png", "scene_000000_boxes.png"):
        assert (out / name).stat().st_size > 500, name
    assert "| **mean (corrected)** |" in capsys.readouterr().out


def test_unknown_estimator_is_named(clean_dataset, tmp_path, capsys):
    assert main(["evaluate", "--data", str(clean_dataset), "--estimator", "magic", "--out", str(tmp_path)]) == 2
    assert "magic" in capsys.readouterr().err


def test_a_network_checkpoint_is_an_estimator_that_needs_no_ground_truth(clean_dataset, tmp_path, capsys):
    import hashlib

    import torch

    from selfsrpe.estimators.network import NetworkEstimator
    from selfsrpe.model.checkpoint import save_checkpoint
    from selfsrpe.model.network import SelfSRPE
    from model_fixtures import TINY

    torch.manual_seed(0)
    run = tmp_path / "run"
    save_checkpoint(SelfSRPE(TINY), run / "model.pt")
    obs_only = tmp_path / "obs_only"
    shutil.copytree(clean_dataset, obs_only)
    shutil.rmtree(obs_only / layout.GROUND_TRUTH)
    reader = ObservationReader(obs_only)
    est = NetworkEstimator.from_checkpoint(run)
    scene = reader.scene(reader.indices[0])
    (view,) = est.estimate(scene, reader.priors())
    assert [e.instance_id for e in view] == scene.views[0].instance_ids.tolist()
    for e in view:
        assert np.allclose(e.rotation @ e.rotation.T, np.eye(3), atol=1e-5) and np.linalg.det(e.rotation) > 0
        assert e.scale > 0 and 0 < e.score <= 1 and np.linalg.norm(e.size) == pytest.approx(1.0)
        assert e.shape.shape == (TINY.shape_points, 3)
    out = tmp_path / "report"
    assert main(["evaluate", "--data", str(clean_dataset), "--estimator", str(run / "model.pt"), "--out", str(out),
                 "--max-scenes", "1", "--overlays", "0"]) == 0
    record = json.loads((out / "metrics.json").read_text())["estimator_record"]
    assert record["configuration"]["checkpoint_sha256"] == hashlib.sha256((run / "model.pt").read_bytes()).hexdigest()
    assert record["configuration"]["model"]["shape_points"] == TINY.shape_points and record["seed"] == 0
    assert main(["evaluate", "--data", str(clean_dataset), "--estimator", str(tmp_path / "obs_only"),
                 "--out", str(out)]) == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_metrics_json_records_estimator_configuration_seed_software_and_manifest_hash(clean_dataset, tmp_path):
    import hashlib

    import torch

    from selfsrpe.estimators.icp import IcpEstimator
    from simgen.dataset.manifest import software_versions

    est = IcpEstimator(num_start_rotations=6, coarse_iterations=2, expand_best=0, top_k=1, iterations=2, seed=5)
    m = evaluate_estimator(est, clean_dataset, tmp_path, max_scenes=1, overlay_scenes=0, progress=False).metrics
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["estimator"] == "icp" and saved["seed"] == 5
    record = saved["estimator_record"]
    assert record["class"] == "selfsrpe.estimators.icp.IcpEstimator" and record["seed"] == 5
    assert record["configuration"]["num_start_rotations"] == 6 and record["configuration"]["seed"] == 5
    assert record["configuration"]["scale_bounds"] == [0.8, 2.5]
    manifest = (clean_dataset / layout.MANIFEST).read_bytes()
    assert saved["dataset_manifest_sha256"] == hashlib.sha256(manifest).hexdigest()
    assert saved["scene_indices"] == ObservationReader(clean_dataset).indices[:1]
    software = saved["software"]
    assert software["torch"] == torch.__version__ and len(software["selfsrpe-source"]) == 16
    assert set(software_versions()) <= set(software)
    assert m["dataset_manifest_sha256"] == saved["dataset_manifest_sha256"]
    assert saved["dataset_manifest_sha256"][:16] in (tmp_path / "metrics.md").read_text()


def test_cli_sets_the_icp_configuration_from_yaml(clean_dataset, tmp_path, capsys):
    config = tmp_path / "icp.yaml"
    config.write_text("num_start_rotations: 6\ncoarse_iterations: 2\nexpand_best: 0\ntop_k: 1\niterations: 2\n"
                      "seed: 4\n")
    out = tmp_path / "report"
    assert main(["evaluate", "--data", str(clean_dataset), "--estimator", "icp", "--estimator-config", str(config),
                 "--out", str(out), "--max-scenes", "1", "--overlays", "0"]) == 0
    record = json.loads((out / "metrics.json").read_text())["estimator_record"]
    assert record["configuration"]["num_start_rotations"] == 6 and record["configuration"]["iterations"] == 2
    assert record["seed"] == 4  # from the file; --seed would override it
    config.write_text("iterations: 2\nwarp_speed: 9\n")
    assert main(["evaluate", "--data", str(clean_dataset), "--estimator", "icp", "--estimator-config", str(config),
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "icp.yaml" in err and "warp_speed" in err
    assert main(["evaluate", "--data", str(clean_dataset), "--estimator", "centroid", "--estimator-config",
                 str(config), "--out", str(out)]) == 2
    assert "takes no configuration" in capsys.readouterr().err


def test_protocol_switch_is_recorded_and_both_mean_rows_are_reported(clean_dataset, tmp_path, capsys):
    for protocol in ("corrected", "nocs"):
        out = tmp_path / protocol
        assert main(["evaluate", "--data", str(clean_dataset), "--estimator", "centroid", "--out", str(out),
                     "--max-scenes", "1", "--overlays", "0", "--protocol", protocol]) == 0
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["protocol"] == protocol
        assert set(metrics["protocols"]) == {"corrected", "nocs"}
        for key in HEADLINE_KEYS:
            assert metrics["mean"][key] == metrics["protocols"][protocol]["mean"][key] or (
                metrics["mean"][key] != metrics["mean"][key])  # NaN equals nothing
        report = (out / "metrics.md").read_text()
        other = "nocs" if protocol == "corrected" else "corrected"
        assert f"**mean ({protocol})**" in report and f"| mean ({other}) |" in report
        assert "`nocs` — nocs: NOCS/SPD reference code" in report
    with pytest.raises(SystemExit):
        main(["evaluate", "--data", str(clean_dataset), "--estimator", "centroid", "--out", str(tmp_path / "x"),
              "--protocol", "spd"])
    assert "invalid choice: 'spd'" in capsys.readouterr().err
