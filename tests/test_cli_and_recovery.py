"""Command line, bad inputs, and crash recovery (SIGKILL then --resume)."""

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


def test_killed_generation_resumes_to_the_same_dataset(clean_dataset, tmp_path, cache_dir):
    recipe_path = _recipe_file(tmp_path, tiny("tabletop"))
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "simgen.cli", "generate", "--scene", str(recipe_path), "--num-scenes", "12",
           "--out", str(out), "--seed", "11", "--workers", "2", "--cache-dir", str(cache_dir)]
    env = dict(os.environ, PYOPENGL_PLATFORM="egl")
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if len(list((out / layout.OBSERVATIONS).glob("scene_*.npz"))) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "generation finished before it could be killed; make the run longer"
    os.killpg(proc.pid, signal.SIGKILL)  # the parent and its workers, mid-write
    proc.wait()
    done_before = len(list((out / layout.OBSERVATIONS).glob("scene_*.npz")))
    assert 2 <= done_before < 12
    assert read_manifest(out)["status"] == "incomplete"

    assert main(cmd[3:] + ["--resume"]) == 0
    m = read_manifest(out)
    assert m["status"] == "complete" and len(m["scenes"]) == 12
    assert not list(out.rglob(".tmp-*")), "partial files must be cleaned up"
    assert sorted(p.name for p in (out / layout.OBSERVATIONS).iterdir()) == [f"scene_{i:06d}.npz" for i in range(12)]
    for i in range(12):
        assert m["scenes"][layout.scene_name(i)]["observation_sha256"] == file_sha256(layout.observation_path(out, i))
    # same seed, same recipe: identical to the uninterrupted run
    reference = read_manifest(clean_dataset)["scenes"]
    assert {k: m["scenes"][k] for k in reference} == reference


def test_preview_and_info(clean_dataset, tmp_path, capsys):
    assert main(["preview", str(clean_dataset), "--scenes", "0", "1", "--out", str(tmp_path)]) == 0
    for i in (0, 1):
        png = tmp_path / f"scene_{i:06d}.png"
        assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    assert main(["info", str(clean_dataset)]) == 0
    out = capsys.readouterr().out
    assert "6 / 6 scenes (complete)" in out and "tabletop" in out
