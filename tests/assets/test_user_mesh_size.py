"""Real sizes of user meshes: a per-instance size distribution (range mode), the file's own units
(file mode), order-independent seeding, and the recipe keys ``assets.user_mesh_size``."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import trimesh

from simgen.assets.base import AssetError
from simgen.assets.families import FAMILIES
from simgen.assets.library import build_asset_pool
from simgen.assets.user_meshes import load_user_meshes
from simgen.config import ConfigError
from simgen.recipe import (DEFAULT_USER_MESH_DIAGONAL_RANGE, AssetsConfig, UserMeshSizeConfig, load_recipe,
                           recipe_from_mapping)

#: A closed box 0.1 x 0.2 x 0.3 (file units); its diagonal is sqrt(0.14) = 0.3742.
BOX_EXTENTS = (0.1, 0.2, 0.3)
BOX_DIAGONAL = float(np.linalg.norm(BOX_EXTENTS))


def box_folder(root: Path, names: dict[str, list[str]], scale: float = 1.0) -> Path:
    """``root/<category>/<name>.stl``: boxes of ``BOX_EXTENTS * scale`` file units."""
    for category, stems in names.items():
        (root / category).mkdir(parents=True, exist_ok=True)
        for stem in stems:
            trimesh.creation.box(extents=np.array(BOX_EXTENTS) * scale).export(root / category / f"{stem}.stl")
    return root


def scales(pool) -> dict[str, float]:
    return {a.asset_id: a.metric_scale for a in pool.all_assets()}


def test_user_meshes_of_a_category_get_a_spread_of_real_sizes(tmp_path):
    # Issue 8 (5): every mesh of a category used to get one metric scale (trivially predictable).
    root = box_folder(tmp_path, {"can": [f"c{k:02d}" for k in range(24)], "bowl": ["b0", "b1"]})
    config = AssetsConfig(source="folder", user_mesh_root=str(root))
    can = np.array([a.metric_scale for a in build_asset_pool(config, ("can",), seed=7).by_category["can"]])
    lo, hi = DEFAULT_USER_MESH_DIAGONAL_RANGE["can"]
    assert np.all((lo <= can) & (can <= hi))
    assert len(np.unique(can)) == len(can)
    assert can.std() > 0.5 * (hi - lo) / np.sqrt(12), "spread over the range (uniform: std = width / sqrt 12)"


def test_size_draws_depend_on_seed_category_and_file_name_only(tmp_path):
    config = AssetsConfig(source="folder", user_mesh_root=str(tmp_path / "a"))
    box_folder(tmp_path / "a", {"bowl": ["b0", "b1", "b2"], "can": ["c0"]})
    both = scales(build_asset_pool(config, ("bowl", "can"), seed=7))
    reordered = scales(build_asset_pool(config, ("can", "bowl"), seed=7))
    bowls_only = scales(build_asset_pool(config, ("bowl",), seed=7))
    assert both == reordered
    assert {k: v for k, v in both.items() if k.startswith("bowl")} == bowls_only
    # Another file in the folder (sorting before the others) does not move their draws.
    box_folder(tmp_path / "b", {"bowl": ["a_new", "b0", "b1", "b2"]})
    more = scales(build_asset_pool(AssetsConfig(source="folder", user_mesh_root=str(tmp_path / "b")), ("bowl",), seed=7))
    assert {k: more[k] for k in bowls_only} == bowls_only
    assert scales(build_asset_pool(config, ("bowl",), seed=8)) != bowls_only


def test_range_mode_uses_the_recipe_ranges_per_category(tmp_path):
    box_folder(tmp_path, {"bowl": ["b0", "b1"], "can": ["c0"]})
    size = UserMeshSizeConfig(diagonal_range={"bowl": (0.30, 0.31)})
    assets = load_user_meshes(tmp_path, seed=1, size=size).assets
    got = {a.asset_id: a.metric_scale for a in assets}
    assert all(0.30 <= got[k] <= 0.31 for k in ("bowl-b0", "bowl-b1"))
    lo, hi = DEFAULT_USER_MESH_DIAGONAL_RANGE["can"]
    assert lo <= got["can-c0"] <= hi  # categories left out keep their default range


def test_default_ranges_span_the_procedural_families():
    assert sorted(DEFAULT_USER_MESH_DIAGONAL_RANGE) == sorted(FAMILIES)
    rng = np.random.default_rng(0)
    for category, family in FAMILIES.items():
        lo, hi = DEFAULT_USER_MESH_DIAGONAL_RANGE[category]
        for _ in range(5):
            mesh, _ = family.build(family.sample_params(rng))
            assert lo <= np.linalg.norm(mesh.extents) <= hi, category


@pytest.mark.parametrize("unit, factor", [("mm", 1000.0), ("cm", 100.0), ("m", 1.0)])
def test_file_mode_keeps_the_files_size_in_its_declared_unit(tmp_path, unit, factor):
    box_folder(tmp_path, {"bowl": ["b0", "b1"]}, scale=factor * 0.5)  # 0.187 m across, in `unit`
    assets = load_user_meshes(tmp_path, seed=1, size=UserMeshSizeConfig(mode="file", unit=unit)).assets
    for asset in assets:
        assert asset.metric_scale == pytest.approx(0.5 * BOX_DIAGONAL, rel=1e-6)  # STL stores float32
    jittered = load_user_meshes(tmp_path, seed=1, size=UserMeshSizeConfig(mode="file", unit=unit, jitter=0.2)).assets
    ratios = np.array([a.metric_scale / (0.5 * BOX_DIAGONAL) for a in jittered])
    assert np.all((0.8 <= ratios) & (ratios <= 1.2)) and ratios[0] != ratios[1]


def test_file_mode_names_a_file_whose_size_is_implausible_in_the_declared_unit(tmp_path):
    box_folder(tmp_path, {"laptop": ["in_mm"]}, scale=500.0)  # 187 mm across, declared as metres
    path = tmp_path / "laptop" / "in_mm.stl"
    size = UserMeshSizeConfig(mode="file", unit="m")
    with pytest.raises(AssetError, match=f"{re.escape(str(path))}: bounding-box diagonal 187.* m .*unit"):
        load_user_meshes(tmp_path, seed=0, size=size)
    box_folder(tmp_path, {"laptop": ["ok"]}, scale=0.5)
    with pytest.warns(UserWarning, match="in_mm.stl"):
        load = load_user_meshes(tmp_path, seed=0, size=size, lenient=True)
    assert [a.asset_id for a in load.assets] == ["laptop-ok"] and len(load.skipped) == 1


def test_recipe_keys_load_from_yaml_with_defaults_and_errors_naming_the_key(tmp_path):
    default = recipe_from_mapping({}).assets
    assert default.user_mesh_size.mode == "range" and default.user_mug_handle == "auto"
    assert default.user_mesh_size.diagonal_range == DEFAULT_USER_MESH_DIAGONAL_RANGE
    path = tmp_path / "r.yaml"
    path.write_text("assets:\n  source: folder\n  user_mesh_root: meshes\n  user_mug_handle: declared\n"
                    "  user_mesh_size: {mode: file, unit: mm, jitter: 0.1}\n")
    assets = load_recipe(path).assets
    assert assets.user_mesh_size == UserMeshSizeConfig(mode="file", unit="mm", jitter=0.1)
    assert assets.user_mug_handle == "declared"
    bad = {
        "user_mesh_size: {mode: scaled}": r"assets\.user_mesh_size\.mode: unknown mode 'scaled'; accepted: range, file",
        "user_mesh_size: {mode: file}": r"assets\.user_mesh_size\.unit: missing; .*m, cm, mm",
        "user_mesh_size: {mode: file, unit: inch}": r"assets\.user_mesh_size\.unit: unknown unit 'inch'",
        "user_mesh_size: {unit: mm}": r"assets\.user_mesh_size\.unit applies to mode 'file' only",
        "user_mesh_size: {jitter: 0.1}": r"assets\.user_mesh_size\.jitter applies to mode 'file' only",
        "user_mesh_size: {mode: file, unit: m, jitter: 0.7}": r"assets\.user_mesh_size\.jitter = 0\.7",
        "user_mesh_size: {diagonal_range: {teapot: [0.1, 0.2]}}": r"diagonal_range: unknown category 'teapot'",
        "user_mesh_size: {diagonal_range: {mug: [0.2, 0.1]}}": r"diagonal_range\.mug: bad range \[0\.2, 0\.1\]",
        "user_mesh_size: {diagonal_range: {mug: [0.0, 0.1]}}": r"diagonal_range\.mug: bad range.*>= 0\.01",
        "user_mesh_size: {units: mm}": r"user_mesh_size: unknown key 'units'",
        "user_mug_handle: detect": r"assets\.user_mug_handle: unknown mode 'detect'; accepted: auto, declared",
    }
    for text, message in bad.items():
        path.write_text(f"assets:\n  {text}\n")
        with pytest.raises(ConfigError, match=rf"r\.yaml.*{message}"):
            load_recipe(path)


def test_a_stored_recipe_reloads_to_the_same_sizes_config():
    from simgen.config import as_plain_dict

    recipe = recipe_from_mapping({"assets": {"user_mesh_size": {"diagonal_range": {"mug": [0.12, 0.18]}}}})
    assert recipe.assets.user_mesh_size.diagonal_range["mug"] == (0.12, 0.18)
    assert recipe_from_mapping(as_plain_dict(recipe)) == recipe  # e.g. from a manifest, for --resume
