from pathlib import Path

import pytest

from simgen.config import ConfigError
from simgen.recipe import Recipe, load_recipe

SCENES = Path(__file__).resolve().parents[1] / "scenes"


@pytest.mark.parametrize("name", ["tabletop", "packed", "pile", "single"])
def test_shipped_recipes_load(name):
    recipe = load_recipe(SCENES / f"{name}.yaml")
    assert isinstance(recipe, Recipe)
    assert recipe.name == name


def _write(tmp_path, text):
    path = tmp_path / "r.yaml"
    path.write_text(text)
    return path


def test_unknown_key_is_named(tmp_path):
    path = _write(tmp_path, "name: x\ncamera:\n  distanse: [0.5, 1.0]\n")
    with pytest.raises(ConfigError, match=r"r\.yaml.*camera.*unknown key 'distanse'"):
        load_recipe(path)


def test_unknown_top_level_key(tmp_path):
    with pytest.raises(ConfigError, match="unknown key 'lighting'"):
        load_recipe(_write(tmp_path, "lighting: bright\n"))


def test_bad_range_is_named(tmp_path):
    with pytest.raises(ConfigError, match=r"camera\.distance.*bad range \[1\.0, 0\.5\]"):
        load_recipe(_write(tmp_path, "camera:\n  distance: [1.0, 0.5]\n"))


def test_unknown_category_is_named(tmp_path):
    with pytest.raises(ConfigError, match="unknown category 'teapot'"):
        load_recipe(_write(tmp_path, "objects:\n  categories: [mug, teapot]\n"))


def test_wrong_type_is_named(tmp_path):
    with pytest.raises(ConfigError, match=r"objects\.count\[0\].*expected an integer"):
        load_recipe(_write(tmp_path, "objects:\n  count: [two, 3]\n"))


def test_unknown_placement_mode(tmp_path):
    with pytest.raises(ConfigError, match="placement.mode.*'stack'"):
        load_recipe(_write(tmp_path, "placement:\n  mode: stack\n"))


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="nope.yaml"):
        load_recipe(tmp_path / "nope.yaml")


def test_defaults_are_real275():
    cam = Recipe().camera
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (640, 480, 591.0125, 590.16775, 322.525, 244.11084)
