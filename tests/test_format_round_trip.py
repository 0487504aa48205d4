"""native -> ``simgen export --format nocs|bop`` -> import: the same observations (to the depth
quantisation; colour exactly), the same ground truth and the same metrics.

Tolerances, and why:
* depth: half the stored unit (NOCS 1 mm, BOP ``depth_scale`` mm); points: their back-projection,
  at most one unit in norm (the pixel draw itself is the same: same pixels, same order);
* normals are re-estimated from the quantised points (16 neighbours a few mm apart), so they tilt
  by up to a few degrees: median angle under 2 degrees;
* poses and sizes: float32 round trip (1e-5); metrics of the same estimates: exact (1e-6), but the
  Chamfer distance within 3 %: the importer samples the complete-shape points anew from the
  exported mesh (4096 points), the native ones are another sample of the same surface;
* ICP itself is not compared instance by instance: it is discontinuous in its input (a 0.05 mm
  change of the points flips some multi-start selections, a 1 um change does not), so the same
  ICP estimates (made once) are scored against both ground truths instead.
"""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import tiny
from simgen.dataset.formats import open_observations
from simgen.dataset.formats_truth import open_ground_truth
from simgen.dataset.import_common import ImportedDatasetWarning

FORMATS = ("nocs", "bop")
#: A fast ICP (the comparison needs imperfect estimates, not good ones).
ICP_CHEAP = dict(num_start_rotations=6, box_expansions=False, top_k=1, iterations=5, coarse_iterations=5, expand_best=1,
                 expand_iterations=3, coarse_points=128, coarse_prior_points=256, workers=1)


@pytest.fixture(scope="module")
def exported(tmp_path_factory, cache_dir) -> dict[str, Path]:
    from simgen.cli import main as simgen_main
    from simgen.generate import generate_dataset

    root = tmp_path_factory.mktemp("round_trip")
    recipe = tiny("tabletop", sensor__depth_model="kinect", sensor__mask_noise_max_pixels=2,
                  observation__gt_dense_points=4096, camera__views=2, appearance__enabled=True)
    generate_dataset(recipe, root / "native", num_scenes=2, seed=11, workers=1, cache_dir=cache_dir, progress=False)
    out = {"native": root / "native"}
    for fmt in FORMATS:
        assert simgen_main(["export", "--format", fmt, str(root / "native"), str(root / fmt)]) == 0
        out[fmt] = root / fmt
    return out


def _quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ImportedDatasetWarning)
        return fn(*args, **kwargs)


def _without_ground_truth(src: Path, dst: Path) -> Path:
    """A copy of an export with everything but observations deleted: NOCS gts/ and obj_models/,
    BOP scene_gt*.json and models/ (what a trainer must never need)."""
    shutil.copytree(src, dst)
    for path in [*dst.glob("gts"), *dst.glob("obj_models"), *dst.glob("models")]:
        shutil.rmtree(path)
    for path in dst.rglob("scene_gt*.json"):
        path.unlink()
    return dst


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_gives_the_same_observations(exported, fmt, tmp_path):
    native = open_observations(exported["native"])
    imported = _quiet(open_observations, _without_ground_truth(exported[fmt], tmp_path / fmt))
    assert imported.indices == native.indices and imported.categories == native.categories
    unit_m = json.loads((exported[fmt] / "simgen_export.json").read_text())["depth_unit_mm"] / 1000.0
    angles = []
    for index in native.indices:
        a_scene, b_scene = native.scene(index), imported.scene(index)
        assert len(a_scene.views) == len(b_scene.views) == 2
        for a, b in zip(a_scene.views, b_scene.views):
            np.testing.assert_array_equal(b.instance_ids, a.instance_ids)
            np.testing.assert_array_equal(b.categories, a.categories)
            np.testing.assert_array_equal(b.visible_pixels, a.visible_pixels)
            np.testing.assert_array_equal(b.bbox_2d, a.bbox_2d)
            np.testing.assert_array_equal(b.instance_mask, a.instance_mask)  # the noisy (detector) mask
            np.testing.assert_array_equal(b.intrinsics, a.intrinsics)
            assert a.rgb is not None and a.point_rgb is not None
            np.testing.assert_array_equal(b.rgb, a.rgb)  # colour is lossless (8-bit PNG)
            np.testing.assert_array_equal(b.point_rgb, a.point_rgb)
            np.testing.assert_allclose(b.camera_to_world, a.camera_to_world, atol=1e-6)
            assert np.abs(b.depth - a.depth).max() <= unit_m / 2 + 1e-6
            np.testing.assert_array_equal(b.depth > 0, a.depth > 0)
            assert b.points.shape == a.points.shape and len(a.points) > 0
            assert np.linalg.norm(b.points - a.points, axis=-1).max() <= unit_m + 1e-6
            angles.append(np.degrees(np.arccos(np.clip((a.normals * b.normals).sum(-1), -1, 1))).ravel())
    assert np.median(np.concatenate(angles)) < 2.0


def _handles_recorded(root: Path, fmt: str) -> bool:
    if fmt == "nocs":
        return True  # gt_handle_visibility
    frames = json.loads((root / "simgen_export.json").read_text())["frames"]
    if all("handle_visible" in f for f in frames):
        return True
    scene_gt = json.loads(next(root.glob("*/000000/scene_gt.json")).read_text())
    return all("handle_visible" in a for anns in scene_gt.values() for a in anns)


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_gives_the_same_ground_truth(exported, fmt):
    from simgen.dataset.ground_truth_reader import GroundTruthReader

    native = GroundTruthReader(exported["native"])
    imported = _quiet(open_ground_truth, exported[fmt])
    handles = _handles_recorded(exported[fmt], fmt)
    for index in (0, 1):
        for v in (0, 1):
            a_view, b_view = native.view(index, v), imported.view(index, v)
            assert [g.instance_id for g in b_view] == [g.instance_id for g in a_view]
            for a, b in zip(a_view, b_view):
                assert (b.category, b.observed) == (a.category, a.observed)
                if fmt == "bop":  # px_count_visib of the clean mask; NOCS keeps only the observed (noisy) mask
                    assert b.visible_pixels == a.visible_pixels
                np.testing.assert_allclose(b.nocs_to_camera, a.nocs_to_camera, atol=1e-5)
                np.testing.assert_allclose(b.size, a.size, atol=1e-5)
                if a.category == "mug" and not handles:  # BOP has no handle flag: NOCS's default, visible
                    assert b.handle_visible
                else:
                    assert (b.handle_visible, b.symmetric_about_y) == (a.handle_visible, a.symmetric_about_y)
                dense_a, dense_b = native.asset(a.asset_id).dense_points, imported.asset(b.asset_id).dense_points
                np.testing.assert_allclose(dense_b.min(0), dense_a.min(0), atol=5e-3)  # the same surface
                np.testing.assert_allclose(dense_b.max(0), dense_a.max(0), atol=5e-3)


def test_training_reads_the_same_pool_and_labels(exported):
    from selfsrpe.training.observed import ObservedPool
    from selfsrpe.training.supervised import GroundTruthLabels

    native = ObservedPool([exported["native"]], progress=False)
    labels_native = GroundTruthLabels([exported["native"]])
    for fmt in FORMATS:
        pool = _quiet(ObservedPool, [exported[fmt]], progress=False, data_format=fmt)
        assert [(x.key, x.category, len(x.points)) for x in pool.instances] == \
               [(x.key, x.category, len(x.points)) for x in native.instances]
        labels = _quiet(GroundTruthLabels, [exported[fmt]], data_format=fmt)
        for x in pool.instances[:3]:
            R, t, s, _ = labels.label(x.key, 16, np.random.default_rng(0))
            Rn, tn, sn, _ = labels_native.label(x.key, 16, np.random.default_rng(0))
            np.testing.assert_allclose(R, Rn, atol=1e-5)
            np.testing.assert_allclose(t, tn, atol=1e-6)
            assert s == pytest.approx(sn, rel=1e-5)


def _metrics(path: Path) -> dict:
    return json.loads((path / "metrics.json").read_text())


def test_oracle_scores_the_same_on_native_and_imported(exported, tmp_path):
    from selfsrpe.cli import main

    runs = {}
    for fmt in ("native", *FORMATS):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ImportedDatasetWarning)
            assert main(["evaluate", "--data", str(exported[fmt]), "--estimator", "oracle", "--out",
                         str(tmp_path / fmt), "--overlays", "0"]) == 0
        runs[fmt] = _metrics(tmp_path / fmt)
    assert runs["nocs"]["dataset_format"] == "nocs" and runs["bop"]["dataset_format"] == "bop"
    for fmt in FORMATS:
        for key in ("scenes", "objects", "mean", "per_category", "median_errors", "protocols"):
            assert runs[fmt][key] == runs["native"][key], (fmt, key)
    assert runs["native"]["objects"] > 8 and runs["native"]["mean"]["iou75"] == 100.0


class _Replay:
    """The same estimates on every dataset: ICP run once on the native observations."""

    name = "icp-replay"

    def __init__(self, estimates):
        self.estimates = estimates

    def estimate(self, scene, priors):
        return self.estimates[scene.index]


def test_the_same_estimates_score_the_same_on_native_and_imported(exported, tmp_path):
    from selfsrpe.cli import main
    from selfsrpe.estimators.icp import IcpEstimator
    from selfsrpe.evaluation.runner import evaluate_estimator

    native = open_observations(exported["native"])
    icp = IcpEstimator(ICP_CHEAP)
    replay = _Replay({i: icp.estimate(native.scene(i), native.priors()) for i in native.indices})
    runs = {fmt: _quiet(evaluate_estimator, replay, exported[fmt], tmp_path / fmt, overlay_scenes=0,
                        progress=False).metrics for fmt in ("native", *FORMATS)}
    base = runs["native"]
    # neither perfect nor empty: the comparison means something
    assert base["mean"]["iou25"] > 0 and any(0 < v < 100 for k, v in base["mean"].items() if k != "chamfer"), base["mean"]
    for fmt in FORMATS:
        handles = _handles_recorded(exported[fmt], fmt)
        for category, values in base["per_category"].items():
            if category == "mug" and not handles:
                continue  # rotation metrics of a hidden-handle mug need the flag BOP lacks
            for key, value in values.items():
                tol = 0.03 * value if key == "chamfer" else 1e-6
                assert runs[fmt]["per_category"][category][key] == pytest.approx(value, abs=tol), (fmt, category, key)
            for key, value in base["median_errors"][category].items():
                assert runs[fmt]["median_errors"][category][key] == pytest.approx(value, abs=1e-4)
    # and the command line runs ICP on an import (its own estimates: see the module docstring)
    config = tmp_path / "icp.yaml"
    config.write_text(yaml.safe_dump(ICP_CHEAP))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ImportedDatasetWarning)
        assert main(["evaluate", "--data", str(exported["nocs"]), "--format", "nocs", "--estimator", "icp",
                     "--estimator-config", str(config), "--max-scenes", "1", "--out", str(tmp_path / "cli_icp"),
                     "--overlays", "0"]) == 0
    cli = _metrics(tmp_path / "cli_icp")
    assert cli["estimator"] == "icp" and cli["scenes"] == 1 and cli["objects"] > 0
