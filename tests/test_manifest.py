"""The manifest: software of every run, statistics per scene with totals recomputed from them."""

import shutil

import pytest

import simgen.generate
from conftest import tiny
from simgen.dataset import layout
from simgen.dataset.manifest import read_manifest, software_versions, write_manifest
from simgen.dataset.npz import read_npz
from simgen.generate import generate_dataset

GENERATION_PACKAGES = ("python", "numpy", "scipy", "trimesh", "manifold3d", "pybullet", "pyrender", "PyOpenGL",
                       "open3d", "selfsrpe-testbed")


def test_software_versions_name_every_package_that_shapes_the_output():
    versions = software_versions()
    for name in GENERATION_PACKAGES:
        assert versions.get(name, "not installed") != "not installed", name
    assert len(versions["simgen-source"]) == 16


def test_a_resume_records_its_own_software_and_keeps_the_first_runs(tmp_path, cache_dir, monkeypatch):
    out = tmp_path / "d"
    generate_dataset(tiny("single"), out, 1, seed=3, cache_dir=cache_dir, progress=False)
    first = read_manifest(out)["software"]
    monkeypatch.setattr(simgen.generate, "software_versions", lambda: dict(first, numpy="0.0-other"))
    generate_dataset(tiny("single"), out, 2, seed=3, resume=True, cache_dir=cache_dir, progress=False)
    m = read_manifest(out)
    assert m["software"] == first, "the creating run's versions must survive a resume"
    assert [r["software"]["numpy"] for r in m["runs"]] == [first["numpy"], "0.0-other"]
    assert [r["scenes_written"] for r in m["runs"]] == [[0], [1]]
    assert [r["options"]["num_scenes"] for r in m["runs"]] == [1, 2]


def test_scenes_finished_after_the_last_manifest_update_are_made_again_and_counted(clean_dataset, tmp_path, cache_dir):
    """The crash window: files on disk, no manifest entry. The totals must still be the files'."""
    out = tmp_path / "d"
    shutil.copytree(clean_dataset, out)
    m = read_manifest(out)
    dropped = m["scenes"].pop("scene_000004")
    m["scene_stage_seconds"].pop("scene_000004")
    m["status"] = "incomplete"
    m["statistics"]["objects"] -= dropped["objects"]
    write_manifest(out, m)
    generate_dataset(tiny("tabletop"), out, 6, seed=11, resume=True, cache_dir=cache_dir, progress=False)
    m = read_manifest(out)
    assert m["runs"][-1]["scenes_written"] == [4]
    assert m["scenes"]["scene_000004"] == dropped, "made again, bit for bit"
    gt_objects = sum(len(read_npz(layout.ground_truth_path(out, i))["instance_ids"]) for i in range(6))
    assert m["statistics"]["objects"] == gt_objects == read_manifest(clean_dataset)["statistics"]["objects"]


def test_an_older_manifest_is_readable_but_not_resumed(clean_dataset, tmp_path, cache_dir):
    out = tmp_path / "v1"
    shutil.copytree(clean_dataset, out)
    m = read_manifest(out)
    m["format_version"] = 1
    write_manifest(out, m)
    assert read_manifest(out)["format_version"] == 1
    with pytest.raises(simgen.generate.DatasetError, match="format_version 1.*new --out"):
        generate_dataset(tiny("tabletop"), out, 6, seed=11, resume=True, cache_dir=cache_dir, progress=False)
