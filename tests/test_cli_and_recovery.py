"""Command line, bad inputs, crash recovery (SIGKILL then --resume) and ``simgen recipe show``."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import trimesh
import yaml

from conftest import tiny
from simgen.cli import main
from simgen.config import as_plain_dict
from simgen.dataset import layout
from simgen.dataset.manifest import file_sha256, read_manifest
from simgen.dataset.npz import read_npz
from simgen.generate import DatasetError, generate_dataset


def _recipe_file(tmp_path, recipe, name="r.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(as_plain_dict(recipe)))
    return path


def test_bad_recipe_exits_with_a_message_naming_the_key(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("objects:\n  count: [3, 8]\n  colour: red\n")
    assert main(["generate", "--scene", str(bad), "--num-scenes", "1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "colour" in err


def test_unwritable_output_folder(tmp_path, cache_dir):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(DatasetError, match="a_file.*not writable"):
        generate_dataset(tiny("single"), blocker / "out", 1, seed=0, cache_dir=cache_dir, progress=False)


def test_non_empty_foreign_folder_is_refused(tmp_path, cache_dir):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not empty"):
        generate_dataset(tiny("single"), tmp_path / "x", 1, seed=0, cache_dir=cache_dir, progress=False)


def test_existing_dataset_needs_resume_and_same_seed(clean_dataset, tmp_path, cache_dir):
    with pytest.raises(DatasetError, match="--resume"):
        generate_dataset(tiny("tabletop"), clean_dataset, 6, seed=11, cache_dir=cache_dir, progress=False)
    with pytest.raises(DatasetError, match="seed"):
        generate_dataset(tiny("tabletop"), clean_dataset, 6, seed=12, resume=True, cache_dir=cache_dir, progress=False)
    with pytest.raises(DatasetError, match="different recipe"):
        generate_dataset(tiny("pile"), clean_dataset, 6, seed=11, resume=True, cache_dir=cache_dir, progress=False)


def test_bad_user_mesh_is_named(tmp_path, cache_dir):
    root = tmp_path / "meshes"
    (root / "can").mkdir(parents=True)
    trimesh.creation.cylinder(0.03, 0.1).export(root / "can" / "good.obj")
    open_box = trimesh.creation.box((0.1, 0.1, 0.1))
    open_box.update_faces(np.arange(len(open_box.faces)) > 1)  # drop two triangles: a hole
    open_box.export(root / "can" / "holey.stl")
    recipe = tiny("single", objects__categories=("can",), assets__source="folder", assets__user_mesh_root=str(root))
    with pytest.raises(Exception, match="holey.stl.*watertight"):
        generate_dataset(recipe, tmp_path / "o1", 1, seed=0, cache_dir=cache_dir, progress=False)
    lenient = tiny("single", objects__categories=("can",), assets__source="folder", assets__user_mesh_root=str(root),
                   assets__lenient=True)
    with pytest.warns(UserWarning, match="holey.stl"):
        generate_dataset(lenient, tmp_path / "o2", 1, seed=0, cache_dir=cache_dir, progress=False)
    stats = read_manifest(tmp_path / "o2")["statistics"]
    assert len(stats["skipped_user_meshes"]) == 1 and stats["asset_pool"]["can"] == ["can-good"]


def _ground_truth_totals(out, indices):
    """Objects and observed instance views of the given scenes, counted from their files."""
    objects = observed = 0
    for i in indices:
        objects += len(read_npz(layout.ground_truth_path(out, i))["instance_ids"])
        obs = read_npz(layout.observation_path(out, i))
        observed += sum(len(obs[f"view_{v}/instance_ids"]) for v in range(int(obs["num_views"])))
    return objects, observed


def _recorded_scenes(out) -> int:
    try:
        return len(read_manifest(out)["scenes"])
    except (FileNotFoundError, ValueError):  # not written yet
        return 0


def test_killed_generation_resumes_to_the_same_dataset(clean_dataset, tmp_path, cache_dir):
    recipe_path = _recipe_file(tmp_path, tiny("tabletop"))
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "simgen.cli", "generate", "--scene", str(recipe_path), "--num-scenes", "12",
           "--out", str(out), "--seed", "11", "--workers", "2", "--cache-dir", str(cache_dir)]
    env = dict(os.environ, PYOPENGL_PLATFORM="egl")
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if _recorded_scenes(out) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "generation finished before it could be killed; make the run longer"
    os.killpg(proc.pid, signal.SIGKILL)  # the parent and its workers, mid-write
    proc.wait()
    done_before = len(list((out / layout.OBSERVATIONS).glob("scene_*.npz")))
    assert 2 <= done_before < 12
    killed = read_manifest(out)
    assert killed["status"] == "incomplete"
    (run0,) = killed["runs"]
    assert run0["finished"] is None and len(run0["scenes_written"]) >= 2
    # what a killed run leaves on record is true of the scenes it records
    recorded = [layout.scene_index(n) for n in killed["scenes"]]
    assert (killed["statistics"]["objects"], killed["statistics"]["observed_instance_views"]) == _ground_truth_totals(out, recorded)

    assert main(cmd[3:] + ["--resume"]) == 0
    m = read_manifest(out)
    assert m["status"] == "complete" and len(m["scenes"]) == 12
    assert not list(out.rglob(".tmp-*")), "partial files must be cleaned up"
    assert sorted(p.name for p in (out / layout.OBSERVATIONS).iterdir()) == [f"scene_{i:06d}.npz" for i in range(12)]
    for i in range(12):
        assert m["scenes"][layout.scene_name(i)]["observation_sha256"] == file_sha256(layout.observation_path(out, i))
    # same seed, same recipe: identical to the uninterrupted run (checksums and per-scene statistics)
    reference = read_manifest(clean_dataset)["scenes"]
    assert {k: m["scenes"][k] for k in reference} == reference
    # the totals are those of all twelve scenes, whichever run made them
    stats = m["statistics"]
    assert (stats["objects"], stats["observed_instance_views"]) == _ground_truth_totals(out, range(12))
    assert stats["scenes"] == 12 and set(m["scene_stage_seconds"]) == set(m["scenes"])
    # both runs are on record, each with its software; the first run's versions are not overwritten
    run0, run1 = m["runs"]
    assert run0["finished"] is None and run1["finished"] is not None and "--resume" in run1["command"]
    for run in (run0, run1):
        assert run["software"]["manifold3d"] != "not installed" and "pybullet" in run["software"]
    assert m["software"] == run0["software"]
    assert set(run0["scenes_written"]) | set(run1["scenes_written"]) == set(range(12))
    assert not set(recorded) & set(run1["scenes_written"]), "scenes on record are kept, not made again"


def test_preview_and_info(clean_dataset, tmp_path, capsys):
    assert main(["preview", str(clean_dataset), "--scenes", "0", "1", "--out", str(tmp_path)]) == 0
    for i in (0, 1):
        png = tmp_path / f"scene_{i:06d}.png"
        assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    assert main(["info", str(clean_dataset)]) == 0
    out = capsys.readouterr().out
    assert "6 / 6 scenes (complete)" in out and "tabletop" in out


@pytest.mark.parametrize("recipe_file", ["scenes/packed.yaml", "minimal"])
def test_recipe_show_prints_every_default_as_yaml_that_loads_back(recipe_file, tmp_path, capsys):
    from conftest import REPO
    from simgen.recipe import Recipe, load_recipe, recipe_from_mapping

    if recipe_file == "minimal":
        path = tmp_path / "minimal.yaml"
        path.write_text("name: minimal\nobjects:\n  count: [1, 2]\n")
    else:
        path = REPO / recipe_file
    assert main(["recipe", "show", str(path)]) == 0
    shown = yaml.safe_load(capsys.readouterr().out)
    assert recipe_from_mapping(shown, "shown") == load_recipe(path)

    def keys(d, prefix=""):
        return {prefix + k for k in d} | {x for k, v in d.items() if isinstance(v, dict) for x in keys(v, f"{prefix}{k}.")}

    every_key = keys(as_plain_dict(Recipe()))
    assert keys({k: v for k, v in shown.items()}) >= every_key, f"missing {every_key - keys(shown)}"
