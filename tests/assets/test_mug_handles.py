"""Mug handles of user meshes: the geometric detector against the procedural mugs' exact labels,
handle-less shapes, declared handle parts, and handle visibility in a generated user-mesh dataset."""

from __future__ import annotations

import functools
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh

from simgen.assets.base import PART_BODY, PART_HANDLE, Asset, AssetError
from simgen.assets.families import FAMILIES, _geometry as geo, make_procedural_asset, sample_procedural_asset
from simgen.assets.families.mug import revolve_cup
from simgen.assets.handles import detect_mug_handle
from simgen.assets.nocs import to_nocs
from simgen.assets.user_meshes import load_user_meshes

MUGS = 40


@functools.cache
def procedural_mugs() -> tuple[Asset, ...]:
    rng = np.random.default_rng(20240611)
    return tuple(sample_procedural_asset("mug", rng, f"mug-{k:04d}") for k in range(MUGS))


def agreement(asset: Asset, labels: np.ndarray) -> tuple[float, float, float]:
    """(share of faces labelled alike, share of the handle's area missed, area wrongly called
    handle relative to the handle's area)."""
    truth, found = asset.part_labels == PART_HANDLE, labels == PART_HANDLE
    area = asset.mesh.area_faces
    handle_area = area[truth].sum()
    return float(np.mean(truth == found)), area[truth & ~found].sum() / handle_area, area[found & ~truth].sum() / handle_area


def test_detector_matches_the_exact_labels_of_procedural_mugs():
    scores = np.array([agreement(a, detect_mug_handle(a.mesh)) for a in procedural_mugs()])
    faces, missed, false = scores.T
    # Measured on these 40: faces agree 99.8 % on average (worst mug 98.8 %); 0.2 % of the handle
    # area missed (worst 2.4 %: junction faces within 0.6 mm of the cup); no cup face called handle.
    assert faces.mean() > 0.99 and faces.min() > 0.975, (faces.mean(), faces.min())
    assert missed.mean() < 0.01 and missed.max() < 0.03, (missed.mean(), missed.max())
    assert false.max() == 0.0


def test_detector_tolerates_scan_noise_and_a_handle_off_plus_x():
    rng = np.random.default_rng(0)
    for asset in procedural_mugs()[:10]:
        noisy = asset.mesh.copy()
        noisy.vertices = noisy.vertices + rng.normal(0.0, 0.001, noisy.vertices.shape)  # ~0.2 mm
        faces, missed, false = agreement(asset, detect_mug_handle(noisy))
        assert faces > 0.97 and missed < 0.06 and false < 0.02, (asset.asset_id, faces, missed, false)
        turned = asset.mesh.copy()
        turned.apply_transform(trimesh.transformations.rotation_matrix(np.radians(25.0), [0, 1, 0]))
        turned, _ = to_nocs(turned)
        faces, missed, false = agreement(asset, detect_mug_handle(turned))
        assert faces > 0.97 and false == 0.0, (asset.asset_id, faces, false)


@pytest.mark.parametrize("category", ["can", "bowl", "bottle"])
def test_detector_labels_nothing_on_shapes_without_a_handle(category):
    rng = np.random.default_rng(5)
    for k in range(8):
        asset = sample_procedural_asset(category, rng, f"{category}-{k}")
        assert not np.any(detect_mug_handle(asset.mesh) == PART_HANDLE), asset.asset_id
        noisy = asset.mesh.copy()
        noisy.vertices = noisy.vertices + rng.normal(0.0, 0.003, noisy.vertices.shape)
        assert not np.any(detect_mug_handle(noisy) == PART_HANDLE), asset.asset_id


def test_detector_labels_nothing_on_a_cup_without_its_handle():
    rng = np.random.default_rng(6)
    for _ in range(8):
        cup, _ = to_nocs(geo.to_trimesh(revolve_cup(FAMILIES["mug"].sample_params(rng))))
        labels = detect_mug_handle(cup)
        assert labels.dtype == np.int8 and labels.shape == (len(cup.faces),)
        assert np.all(labels == PART_BODY)


def metric_mug(asset: Asset) -> tuple[trimesh.Trimesh, np.ndarray]:
    return FAMILIES["mug"].build(asset.params)


def test_a_user_mug_file_gets_its_handle_from_the_geometry(tmp_path):
    asset = procedural_mugs()[0]
    mesh, _ = metric_mug(asset)
    (tmp_path / "mug").mkdir()
    mesh.export(tmp_path / "mug" / "scanned.ply")  # geometry only: no part names
    load = load_user_meshes(tmp_path, seed=0)
    (user,) = load.assets
    assert load.mug_handles == {"mug-scanned": "detected"}
    np.testing.assert_array_equal(user.part_labels, detect_mug_handle(user.mesh))
    faces, missed, false = agreement(asset, user.part_labels)  # the file keeps the face order
    assert faces > 0.975 and missed < 0.03 and false == 0.0


def split_by_label(mesh: trimesh.Trimesh, labels: np.ndarray) -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    body = mesh.submesh([np.flatnonzero(labels == PART_BODY)], append=True)
    handle = mesh.submesh([np.flatnonzero(labels == PART_HANDLE)], append=True)
    return body, handle


def write_parts_obj(path: Path, parts: dict[str, trimesh.Trimesh], keyword: str = "o") -> Path:
    """An OBJ with one named object (``o``) or group (``g``) per part, sharing no vertex list."""
    lines, offset = [], 0
    for name, part in parts.items():
        lines.append(f"{keyword} {name}")
        lines += [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in part.vertices]
        lines += ["f " + " ".join(str(offset + i + 1) for i in face) for face in part.faces]
        offset += len(part.vertices)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("keyword", ["o", "g"])
def test_a_declared_handle_part_is_used_exactly(tmp_path, keyword):
    mesh, labels = metric_mug(procedural_mugs()[1])
    body, handle = split_by_label(mesh, labels)
    write_parts_obj(tmp_path / "mug" / "parts.obj", {"cup_body": body, "Mug_Handle": handle}, keyword)
    load = load_user_meshes(tmp_path, seed=0, mug_handle="declared")
    (user,) = load.assets
    assert load.mug_handles == {"mug-parts": "declared"}
    assert user.mesh.is_watertight  # the parts' shared seam is welded by position
    assert_handle_is(user, mesh, handle)


def assert_handle_is(user: Asset, whole: trimesh.Trimesh, handle: trimesh.Trimesh) -> None:
    """The faces labelled handle are exactly the faces of ``handle`` (a part of the metric mesh
    ``whole``), compared by centroid in the NOCS frame whatever order the file's parts load in."""
    assert user.part_labels.shape == (len(user.mesh.faces),)
    found = np.flatnonzero(user.part_labels == PART_HANDLE)
    assert len(found) == len(handle.faces)
    centre, diagonal = whole.bounds.mean(axis=0), np.linalg.norm(whole.extents)
    expected = (handle.triangles_center - centre) / diagonal
    got = user.mesh.triangles_center[found]
    order = lambda p: p[np.lexsort(np.round(p, 6).T)]  # noqa: E731
    np.testing.assert_allclose(order(got), order(expected), atol=1e-6)


def test_a_declared_handle_node_of_a_glb_is_used(tmp_path):
    mesh, labels = metric_mug(procedural_mugs()[2])
    body, handle = split_by_label(mesh, labels)
    scene = trimesh.Scene()
    scene.add_geometry(body, geom_name="body", node_name="body")
    scene.add_geometry(handle, geom_name="mesh_1", node_name="handle")
    (tmp_path / "mug").mkdir()
    scene.export(tmp_path / "mug" / "parts.glb")
    (user,) = load_user_meshes(tmp_path, seed=0, mug_handle="declared").assets
    assert_handle_is(user, mesh, handle)


def test_declared_mode_names_a_mug_without_a_handle_part(tmp_path):
    mesh, _ = metric_mug(procedural_mugs()[0])
    path = tmp_path / "mug" / "plain.stl"
    path.parent.mkdir()
    mesh.export(path)
    with pytest.raises(AssetError, match=f"{re.escape(str(path))}: no part named 'handle'.*user_mug_handle: declared"):
        load_user_meshes(tmp_path, seed=0, mug_handle="declared")
    with pytest.raises(ValueError, match="mug_handle.*'guess'.*auto, declared"):
        load_user_meshes(tmp_path, seed=0, mug_handle="guess")


def test_handle_parts_only_matter_for_mugs_and_handle_less_mugs_are_reported(tmp_path):
    can = make_procedural_asset("can", FAMILIES["can"].mean_params(), "can-0")
    write_parts_obj(tmp_path / "can" / "named.obj", {"handle": can.mesh})  # a name, not a mug
    cup = geo.to_trimesh(revolve_cup(FAMILIES["mug"].mean_params()))
    (tmp_path / "mug").mkdir()
    cup.export(tmp_path / "mug" / "cup.ply")
    with pytest.warns(UserWarning, match=r"1 of 1 user mugs have no handle.*mug-cup.*symmetric"):
        load = load_user_meshes(tmp_path, seed=0)
    assert load.mug_handles == {"mug-cup": "none"}
    assert all(np.all(a.part_labels == PART_BODY) for a in load.assets)


def test_user_mug_dataset_records_handle_visibility(tmp_path, cache_dir):
    """End to end: a folder of unlabelled mug meshes; ground truth must see their handles."""
    from conftest import tiny
    from simgen.dataset.ground_truth_reader import GroundTruthReader
    from simgen.generate import generate_dataset

    root = tmp_path / "meshes"
    (root / "mug").mkdir(parents=True)
    asset = procedural_mugs()[0]
    metric_mug(asset)[0].export(root / "mug" / "scanned.ply")
    recipe = tiny("single", objects__categories=("mug",), assets__source="folder",
                  assets__user_mesh_root=str(root), camera__views=4)
    generate_dataset(recipe, tmp_path / "data", num_scenes=1, seed=1, workers=1, cache_dir=cache_dir, progress=False)
    gt = GroundTruthReader(tmp_path / "data")
    seen = [g.handle_visible for view in range(4) for g in gt.view(0, view)]
    assert any(seen), "no user mug handle was ever visible: handles are not labelled"
    from simgen.assets.library import build_asset_pool

    assert build_asset_pool(recipe.assets, ("mug",), seed=1).mug_handles == {"mug-scanned": "detected"}
    for asset_id in gt.scene_arrays(0)["asset_ids"]:
        assert np.any(gt.asset(str(asset_id)).part_labels == PART_HANDLE)
