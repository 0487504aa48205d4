"""``simgen verify``: every fault named with its file and a non-zero exit; resume redoes bad scenes;
the observation reader warns on an incomplete dataset (without reading ground truth)."""

import shutil
import warnings

import numpy as np
import pytest

from conftest import tiny
from simgen.cli import main
from simgen.dataset import layout
from simgen.dataset.manifest import file_sha256, read_manifest, write_manifest
from simgen.dataset.npz import read_npz, write_npz
from simgen.dataset.observation_reader import ObservationReader
from simgen.generate import generate_dataset

PER_INSTANCE = ("instance_ids", "categories", "points", "normals", "visible_pixels", "bbox_2d")


@pytest.fixture
def dataset(clean_dataset, tmp_path):
    """A private copy of the six-scene clean dataset, to break."""
    out = tmp_path / "data"
    shutil.copytree(clean_dataset, out)
    return out


def _verify(root, capsys) -> tuple[int, str]:
    code = main(["verify", str(root)])
    return code, capsys.readouterr().out


def _rerecord(root, index, which):
    """Put a rewritten file's checksum in the manifest, as a buggy writer would have."""
    m = read_manifest(root)
    path = layout.observation_path(root, index) if which == "observation" else layout.ground_truth_path(root, index)
    m["scenes"][layout.scene_name(index)][f"{which}_sha256"] = file_sha256(path)
    write_manifest(root, m)


def test_a_whole_dataset_verifies(clean_dataset, capsys):
    code, out = _verify(clean_dataset, capsys)
    assert code == 0 and "OK (6 scenes and 6 priors checked)" in out


def test_a_corrupted_byte_is_named(dataset, capsys):
    path = layout.observation_path(dataset, 1)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    code, out = _verify(dataset, capsys)
    assert code == 1 and f"{path}: checksum mismatch" in out


def test_a_deleted_file_is_named(dataset, capsys):
    path = layout.ground_truth_path(dataset, 2)
    path.unlink()
    code, out = _verify(dataset, capsys)
    assert code == 1 and f"{path}: missing" in out


def test_an_instance_dropped_from_the_observations_is_named(dataset, capsys):
    index = next(i for i in range(6) if len(read_npz(layout.observation_path(dataset, i))["view_0/instance_ids"]))
    path = layout.observation_path(dataset, index)
    obs = read_npz(path)
    dropped = int(obs["view_0/instance_ids"][-1])
    for key in PER_INSTANCE:
        obs[f"view_0/{key}"] = obs[f"view_0/{key}"][:-1]
    obs["view_0/instance_mask"] = np.where(obs["view_0/instance_mask"] == dropped, 0, obs["view_0/instance_mask"])
    write_npz(path, obs)
    _rerecord(dataset, index, "observation")
    code, out = _verify(dataset, capsys)
    assert code == 1
    assert f"{path}: view 0: observes instances" in out and f"(only in the ground truth: [{dropped}])" in out
    # the scene's recorded statistics no longer match its files either
    assert f"{layout.scene_name(index)} records" in out and "observed instance views" in out


def test_an_instance_dropped_from_the_ground_truth_is_named(dataset, capsys):
    index = next(i for i in range(6) if len(read_npz(layout.observation_path(dataset, i))["view_0/instance_ids"]))
    obs_ids = read_npz(layout.observation_path(dataset, index))["view_0/instance_ids"]
    path = layout.ground_truth_path(dataset, index)
    gt = read_npz(path)
    keep = gt["instance_ids"] != obs_ids[0]
    for key in list(gt):
        if key != "view_0/instance_mask_clean" and gt[key].ndim and len(gt[key]) == len(keep):
            gt[key] = gt[key][keep]
    write_npz(path, gt)
    _rerecord(dataset, index, "ground_truth")
    code, out = _verify(dataset, capsys)
    assert code == 1
    assert f"{layout.observation_path(dataset, index)}: view 0" in out and f"(only in the observations: [{int(obs_ids[0])}])" in out


def test_a_deleted_prior_is_named(dataset, capsys):
    path = layout.prior_path(dataset, "mug")
    path.unlink()
    code, out = _verify(dataset, capsys)
    assert code == 1 and f"{path}: missing (prior of category 'mug')" in out


def test_an_incomplete_dataset_is_named(dataset, capsys):
    m = read_manifest(dataset)
    m["num_scenes"] = 7
    m["status"] = "incomplete"
    write_manifest(dataset, m)
    (dataset / layout.OBSERVATIONS / ".tmp-123-scene_000006.npz").write_bytes(b"partial")
    code, out = _verify(dataset, capsys)
    assert code == 1
    assert "status 'incomplete'" in out and f"{layout.observation_path(dataset, 6)}: scene 6 of 7 is not recorded" in out
    assert ".tmp-123-scene_000006.npz: partial file" in out


def test_resume_writes_a_bad_kept_scene_again_and_names_it(dataset, clean_dataset, cache_dir, capsys):
    path = layout.observation_path(dataset, 1)
    path.write_bytes(path.read_bytes()[:-10])  # truncated
    with pytest.warns(UserWarning, match=r"scene_000001\.npz: checksum mismatch.*writing scene_000001 again"):
        summary = generate_dataset(tiny("tabletop"), dataset, 6, seed=11, resume=True, cache_dir=cache_dir, progress=False)
    assert summary.scenes_rewritten == [1] and summary.scenes_made == 1 and "1 rewritten" in summary.text()
    assert file_sha256(path) == file_sha256(layout.observation_path(clean_dataset, 1)), "the same bytes again"
    assert list(read_manifest(dataset)["runs"][-1]["scenes_rewritten"]) == ["scene_000001"]
    assert _verify(dataset, capsys)[0] == 0


def test_observation_reader_warns_on_an_incomplete_dataset_without_ground_truth(dataset):
    from simgen.dataset.observation_reader import IncompleteDatasetWarning

    shutil.rmtree(dataset / layout.GROUND_TRUTH)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ObservationReader(dataset)  # complete: no warning, though the ground truth is gone
    layout.observation_path(dataset, 5).unlink()
    layout.prior_path(dataset, "can").unlink()
    with pytest.warns(IncompleteDatasetWarning, match=r"1 of 6 observation files missing \(scene_000005\).*prior.*can"):
        reader = ObservationReader(dataset)
    assert len(reader) == 5 and reader.scene(0).views
