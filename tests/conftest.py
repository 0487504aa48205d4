"""Shared fixtures: tiny recipes and small generated datasets (real pipeline, small sizes)."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import pytest

from simgen.recipe import load_recipe

REPO = Path(__file__).resolve().parents[1]
SCENES = REPO / "scenes"


def tiny(recipe_name: str = "tabletop", **overrides):
    """A scene recipe from scenes/ made small for tests: few objects, few assets, small images."""
    r = load_recipe(SCENES / f"{recipe_name}.yaml")
    r = dataclasses.replace(
        r,
        objects=dataclasses.replace(r.objects, count=(min(r.objects.count[0], 3), min(r.objects.count[1], 4))),
        assets=dataclasses.replace(r.assets, instances_per_category=2),
        camera=dataclasses.replace(r.camera, width=320, height=240, fx=r.camera.fx / 2, fy=r.camera.fy / 2,
                                   cx=r.camera.cx / 2, cy=r.camera.cy / 2),
        observation=dataclasses.replace(r.observation, points_per_instance=256, min_visible_pixels=40,
                                        gt_dense_points=1024, prior_points=512),
    )
    for key, value in overrides.items():
        section, field = key.split("__")
        r = dataclasses.replace(r, **{section: dataclasses.replace(getattr(r, section), **{field: value})})
    return r


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory) -> Path:
    """One collision-shape cache for the whole session (decompositions are computed once)."""
    return tmp_path_factory.mktemp("simgen_cache")


@pytest.fixture(scope="session")
def clean_dataset(tmp_path_factory, cache_dir) -> Path:
    """Six clean-depth tabletop scenes, one worker."""
    from simgen.generate import generate_dataset

    out = tmp_path_factory.mktemp("clean") / "data"
    generate_dataset(tiny("tabletop"), out, num_scenes=6, seed=11, workers=1, cache_dir=cache_dir, progress=False)
    return out
