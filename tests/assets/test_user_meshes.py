"""User meshes: folder layout, per-file validation (strict / lenient), NOCS normalisation."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import trimesh

from simgen.assets.base import PART_BODY, AssetError
from simgen.assets.user_meshes import UserMeshLoad, load_user_meshes
from simgen.recipe import DEFAULT_USER_MESH_DIAGONAL_RANGE

BOX_EXTENTS = (0.1, 0.2, 0.3)
BOX_OFFSET = (5.0, -6.0, 7.0)
SEED = 3


def box() -> trimesh.Trimesh:
    """A closed box off the origin, in arbitrary units."""
    mesh = trimesh.creation.box(extents=BOX_EXTENTS)
    mesh.apply_translation(BOX_OFFSET)
    return mesh


def write(path: Path, mesh: trimesh.Trimesh) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(path)
    return path


def write_text(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def open_box() -> trimesh.Trimesh:
    mesh = box()
    return trimesh.Trimesh(mesh.vertices, mesh.faces[:-1])


def inside_out_face_box() -> trimesh.Trimesh:
    mesh = box()
    faces = mesh.faces.copy()
    faces[0] = faces[0, ::-1]
    return trimesh.Trimesh(mesh.vertices, faces, process=False)


def flat_square() -> trimesh.Trimesh:
    return trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]])


def textured_box_obj(path: Path) -> Path:
    """A box OBJ whose every corner has its own texture coordinate (a UV seam on every edge)."""
    mesh = box()
    lines = [f"v {x} {y} {z}" for x, y, z in mesh.vertices]
    lines += [f"vt {(i % 7) / 7:.3f} {(i % 5) / 5:.3f}" for i in range(3 * len(mesh.faces))]
    lines += ["f " + " ".join(f"{v + 1}/{3 * i + k + 1}" for k, v in enumerate(face))
              for i, face in enumerate(mesh.faces)]
    return write_text(path, "\n".join(lines) + "\n")


def test_every_format_loads_into_the_nocs_frame(tmp_path):
    for suffix in (".obj", ".stl", ".ply", ".glb"):
        write(tmp_path / "mug" / f"box{suffix[1:]}{suffix}", box())
    write_text(tmp_path / "mug" / "notes.txt", "ignored")

    with pytest.warns(UserWarning, match="4 of 4 user mugs have no handle"):  # boxes: nothing sticks out
        result = load_user_meshes(tmp_path, seed=SEED)

    assert isinstance(result, UserMeshLoad) and result.skipped == []
    assert [a.asset_id for a in result.assets] == ["mug-boxglb", "mug-boxobj", "mug-boxply", "mug-boxstl"]
    expected_size = np.array(BOX_EXTENTS) / np.linalg.norm(BOX_EXTENTS)
    for asset in result.assets:
        lo, hi = asset.mesh.bounds
        np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-9)
        assert np.linalg.norm(hi - lo) == pytest.approx(1.0, abs=1e-6)
        np.testing.assert_allclose(asset.size, expected_size, atol=1e-6)  # orientation kept
        assert asset.mesh.is_watertight and asset.mesh.volume > 0
        assert asset.category == "mug"
        lo, hi = DEFAULT_USER_MESH_DIAGONAL_RANGE["mug"]
        assert lo <= asset.metric_scale <= hi
        assert asset.params == {}
        assert Path(asset.source).parent == tmp_path / "mug"
        assert asset.part_labels.dtype == np.int8
        np.testing.assert_array_equal(asset.part_labels, np.full(len(asset.mesh.faces), PART_BODY))


def test_textured_obj_seams_do_not_open_the_surface(tmp_path):
    textured_box_obj(tmp_path / "can" / "textured.obj")
    (asset,) = load_user_meshes(tmp_path, seed=SEED).assets
    assert asset.mesh.is_watertight and len(asset.mesh.vertices) == 8


BAD_FILES = {
    "open.obj": (lambda path: write(path, open_box()), "not watertight"),
    "garbage.ply": (lambda path: write_text(path, "this is not a mesh\n"), "unreadable"),
    "empty.obj": (lambda path: write_text(path, ""), "empty mesh"),
    "flat.stl": (lambda path: write(path, flat_square()), "degenerate"),
    "inside_out.ply": (lambda path: write(path, inside_out_face_box()), "inconsistent winding"),
}


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_strict_mode_raises_naming_the_file_and_reason(tmp_path, name):
    writer, reason = BAD_FILES[name]
    write(tmp_path / "bowl" / "good.obj", box())
    path = writer(tmp_path / "bowl" / name)
    with pytest.raises(AssetError, match=f"{re.escape(str(path))}.*{reason}"):
        load_user_meshes(tmp_path, seed=SEED)


def test_lenient_mode_skips_bad_files_with_a_warning_each(tmp_path):
    write(tmp_path / "bowl" / "good.obj", box())
    bad_paths = {str(writer(tmp_path / "bowl" / name)): reason for name, (writer, reason) in BAD_FILES.items()}

    with pytest.warns(UserWarning) as caught:
        result = load_user_meshes(tmp_path, seed=SEED, lenient=True)

    assert [a.asset_id for a in result.assets] == ["bowl-good"]
    assert len(caught) == len(BAD_FILES)
    assert {path for path, _ in result.skipped} == set(bad_paths)
    for path, reason in result.skipped:
        assert bad_paths[path] in reason
        assert any(path in str(w.message) and bad_paths[path] in str(w.message) for w in caught)


def test_duplicate_asset_ids_are_rejected(tmp_path):
    write(tmp_path / "mug" / "cup.obj", box())
    duplicate = write(tmp_path / "mug" / "cup.stl", box())
    with pytest.raises(AssetError, match=f"{re.escape(str(duplicate))}.*duplicate asset id 'mug-cup'"):
        load_user_meshes(tmp_path, seed=SEED)
    with pytest.warns(UserWarning, match="duplicate"):
        assert len(load_user_meshes(tmp_path, seed=SEED, lenient=True).assets) == 1


def test_unknown_category_folder_is_named_with_the_valid_ones(tmp_path):
    write(tmp_path / "mug" / "a.obj", box())
    write(tmp_path / "mugs" / "b.obj", box())
    with pytest.raises(ValueError, match=r"mugs.*not a category.*'bottle'.*'mug'"):
        load_user_meshes(tmp_path, seed=SEED)


def test_category_selection(tmp_path):
    write(tmp_path / "mug" / "a.obj", box())
    write(tmp_path / "laptop" / "b.obj", box())
    assert [a.asset_id for a in load_user_meshes(tmp_path, seed=SEED, categories=["laptop"]).assets] == ["laptop-b"]
    with pytest.raises(ValueError, match="teapot"):
        load_user_meshes(tmp_path, seed=SEED, categories=["teapot"])


def test_missing_root_is_named(tmp_path):
    missing = tmp_path / "nowhere"
    with pytest.raises(FileNotFoundError, match=re.escape(str(missing))):
        load_user_meshes(missing, seed=SEED)


def test_no_usable_meshes_is_an_error_naming_the_root(tmp_path):
    with pytest.raises(AssetError, match=f"{re.escape(str(tmp_path))}: no usable meshes"):
        load_user_meshes(tmp_path, seed=SEED)
    write(tmp_path / "camera" / "open.obj", open_box())
    with pytest.warns(UserWarning), pytest.raises(AssetError, match="no usable meshes"):
        load_user_meshes(tmp_path, seed=SEED, lenient=True)
