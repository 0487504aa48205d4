"""Procedural families: valid solids, NOCS frame and category conventions, variation, determinism."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import trimesh

from simgen import CATEGORIES
from simgen.assets.base import PART_BODY, PART_HANDLE, Asset
from simgen.assets.families import FAMILIES, make_procedural_asset, sample_procedural_asset
from simgen.assets.families.mug import outer_radius

DRAWS = 10
FACE_BUDGET = 4000

#: Plausible real bounding-box diagonals, metres.
#: Metric comparisons allow 1 micrometre: manifold3d's 2-D operations snap to a fine grid.
MICRON = 1e-6

METRIC_SCALE_RANGE = {
    "bottle": (0.15, 0.36), "bowl": (0.13, 0.34), "camera": (0.12, 0.26),
    "can": (0.09, 0.21), "laptop": (0.30, 0.70), "mug": (0.10, 0.22),
}
#: (axis, lo, hi): the metric extent that defines each category's size, metres.
METRIC_EXTENT_RANGE = {
    "bottle": (1, 0.15, 0.32),   # height
    "bowl": (0, 0.12, 0.22),     # rim diameter
    "camera": (0, 0.10, 0.15),   # body width
    "can": (1, 0.08, 0.16),      # height
    "laptop": (0, 0.28, 0.40),   # width
    "mug": (1, 0.08, 0.12),      # height (the handle stays below the rim)
}


@functools.cache
def draws(category: str) -> tuple[Asset, ...]:
    rng = np.random.default_rng(1234)
    return tuple(sample_procedural_asset(category, rng, f"{category}-{i:04d}") for i in range(DRAWS))


def metric_mesh(asset: Asset) -> trimesh.Trimesh:
    """The family's metric mesh for the asset's parameters (metres, category frame)."""
    mesh, _ = FAMILIES[asset.category].build(asset.params)
    return mesh


def axis_point(asset: Asset, y: float) -> np.ndarray:
    """(1, 3) NOCS point on the revolution axis at NOCS height ``y``; the axis is at the z-extent centre."""
    lo, hi = asset.mesh.bounds
    return np.array([[lo[0] + (hi[2] - lo[2]) / 2, y, 0.0]])


def test_one_family_per_category():
    assert sorted(FAMILIES) == sorted(CATEGORIES)
    assert all(family.category == name for name, family in FAMILIES.items())


def test_unknown_category_names_it_and_the_valid_ones():
    with pytest.raises(ValueError, match=r"'teapot'.*bottle.*mug"):
        make_procedural_asset("teapot", {}, "teapot-0")
    with pytest.raises(ValueError, match="teapot"):
        sample_procedural_asset("teapot", np.random.default_rng(0), "teapot-0")


@pytest.mark.parametrize("category", CATEGORIES)
def test_draws_are_light_closed_solids_in_nocs(category):
    for asset in draws(category):
        mesh = asset.mesh
        assert mesh.is_watertight and mesh.is_winding_consistent, asset.asset_id
        assert mesh.volume > 0.0, asset.asset_id
        assert len(mesh.faces) <= FACE_BUDGET, asset.asset_id
        lo, hi = mesh.bounds
        assert np.linalg.norm(hi - lo) == pytest.approx(1.0, abs=1e-6)
        np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-9)
        assert asset.source == f"procedural:{category}"
        assert asset.category == category


@pytest.mark.parametrize("category", CATEGORIES)
def test_metric_sizes_are_realistic(category):
    scale_lo, scale_hi = METRIC_SCALE_RANGE[category]
    axis, lo, hi = METRIC_EXTENT_RANGE[category]
    for asset in draws(category):
        assert scale_lo < asset.metric_scale < scale_hi, (asset.asset_id, asset.metric_scale)
        extent = asset.metric_scale * asset.size[axis]
        assert lo - MICRON <= extent <= hi + MICRON, (asset.asset_id, axis, extent)


@pytest.mark.parametrize("category", CATEGORIES)
def test_nocs_mesh_is_the_metric_mesh_centred_and_scaled(category):
    asset = draws(category)[0]
    metric = metric_mesh(asset)
    centre = metric.bounds.mean(axis=0)
    np.testing.assert_allclose(asset.mesh.vertices, (metric.vertices - centre) / asset.metric_scale, atol=1e-12)
    assert asset.metric_scale == pytest.approx(np.linalg.norm(metric.extents))


@pytest.mark.parametrize("category", CATEGORIES)
def test_part_labels_one_per_face_handle_only_on_mugs(category):
    for asset in draws(category):
        assert asset.part_labels.dtype == np.int8
        assert asset.part_labels.shape == (len(asset.mesh.faces),)
        has_handle = bool(np.any(asset.part_labels == PART_HANDLE))
        assert has_handle == (category == "mug"), asset.asset_id
        assert set(np.unique(asset.part_labels)) <= {PART_BODY, PART_HANDLE}


@pytest.mark.parametrize("category", ["bottle", "bowl", "can", "mug"])
def test_bodies_are_revolutions_about_y(category):
    for asset in draws(category):
        vertices = asset.mesh.vertices
        if category == "mug":
            vertices = vertices[np.unique(asset.mesh.faces[asset.part_labels == PART_BODY])]
        x_extent, _, z_extent = np.ptp(vertices, axis=0)
        assert x_extent == pytest.approx(z_extent, rel=1e-6), asset.asset_id
        radial = np.linalg.norm(vertices[:, [0, 2]] - axis_point(asset, 0.0)[0, [0, 2]], axis=1)
        assert radial.max() == pytest.approx(z_extent / 2, rel=1e-6), asset.asset_id


@pytest.mark.parametrize("category", ["mug", "bowl"])
def test_containers_are_open_at_the_top_and_closed_at_the_bottom(category):
    for asset in draws(category):
        lo, hi = asset.mesh.bounds
        p = asset.params
        floor = p["bottom_thickness"] / 2 if category == "mug" else p["foot_height"] + p["wall_thickness"] / 2
        inside_floor = axis_point(asset, lo[1] + floor / asset.metric_scale)
        in_cavity = axis_point(asset, lo[1] + 0.8 * (hi[1] - lo[1]))
        assert asset.mesh.contains(inside_floor)[0], asset.asset_id
        assert not asset.mesh.contains(in_cavity)[0], asset.asset_id


@pytest.mark.parametrize("category", ["bottle", "can"])
def test_closed_bodies_are_solid_on_the_axis(category):
    for asset in draws(category):
        lo, hi = asset.mesh.bounds
        points = np.vstack([axis_point(asset, lo[1] + f * (hi[1] - lo[1])) for f in (0.5, 0.9)])
        assert asset.mesh.contains(points).all(), asset.asset_id


def test_mug_handle_faces_lie_outside_the_body_toward_plus_x():
    for asset in draws("mug"):
        metric, labels = FAMILIES["mug"].build(asset.params)
        np.testing.assert_array_equal(labels, asset.part_labels)
        centroids = metric.triangles_center
        radial = np.linalg.norm(centroids[:, [0, 2]], axis=1)
        wall = np.array([outer_radius(asset.params, y) for y in centroids[:, 1]])
        handle = labels == PART_HANDLE
        assert asset.mesh.triangles_center[handle, 0].mean() > 0.0
        assert np.all(centroids[handle, 0] > 0.0), asset.asset_id
        assert np.all(radial[handle] > wall[handle] - 5e-4), asset.asset_id  # never inside the cup
        assert np.all(radial[~handle] <= max(asset.params["radius"], asset.params["bottom_radius"]) + MICRON)
        assert centroids[handle, 1].max() < asset.params["height"]  # below the rim


def test_bottle_narrows_to_the_neck_at_the_top():
    for asset in draws("bottle"):
        vertices = asset.mesh.vertices
        radial = np.linalg.norm(vertices[:, [0, 2]], axis=1)
        lo, hi = asset.mesh.bounds
        height = (vertices[:, 1] - lo[1]) / (hi[1] - lo[1])
        top, bottom = radial[height > 0.9].max(), radial[height < 0.1].max()
        assert top < 0.7 * bottom, asset.asset_id
        assert bottom == pytest.approx(radial.max()), asset.asset_id


def test_laptop_base_lies_flat_toward_plus_z_and_lid_rises_at_minus_z():
    for asset in draws("laptop"):
        p = asset.params
        mesh = metric_mesh(asset)
        vertices = mesh.vertices
        np.testing.assert_allclose(np.abs(vertices[:, 0]), p["width"] / 2)  # a prism along x
        assert vertices[:, 1].min() == pytest.approx(0.0, abs=MICRON)
        points, _ = trimesh.sample.sample_surface(mesh, 4000, seed=0)
        lid = points[points[:, 1] > p["base_thickness"] + 0.01]
        base = points[points[:, 1] < p["base_front_thickness"] / 2]
        assert lid[:, 2].mean() < base[:, 2].mean(), asset.asset_id
        assert lid[:, 2].min() < 0.01, asset.asset_id  # the lid starts at the hinge, z = 0
        assert vertices[:, 2].max() == pytest.approx(p["depth"], abs=MICRON)
        front = vertices[np.argmax(vertices[:, 2])]
        assert front[1] <= p["base_thickness"], asset.asset_id  # the base's front edge is front-most
        lid_height = p["base_thickness"] + p["lid_depth"] * np.sin(p["opening_angle"])
        assert vertices[:, 1].max() == pytest.approx(lid_height, rel=0.05), asset.asset_id


def test_camera_lens_is_the_front_most_part_along_plus_z():
    for asset in draws("camera"):
        p = asset.params
        vertices = metric_mesh(asset).vertices
        front = vertices[vertices[:, 2] > p["body_depth"] + p["grip_depth"] + 1e-4]
        assert len(front), asset.asset_id
        off_axis = np.linalg.norm(front[:, :2] - [p["lens_x"], p["lens_y"]], axis=1)
        lens_radius = max(p["mount_radius"], p["lens_radius"] * p["lens_flare"])
        assert off_axis.max() <= lens_radius + MICRON, asset.asset_id
        assert vertices[:, 2].max() == pytest.approx(p["body_depth"] + p["lens_length"], abs=MICRON)
        assert np.ptp(vertices[:, 0]) == pytest.approx(p["body_width"], abs=MICRON)  # width along x
        assert vertices[:, 1].max() == pytest.approx(p["body_height"] + p["hump_height"], abs=MICRON)


def _surface_distance(a: trimesh.Trimesh, b: trimesh.Trimesh, count: int = 400) -> float:
    points, _ = trimesh.sample.sample_surface(a, count, seed=0)
    _, distance, _ = trimesh.proximity.closest_point(b, points)
    return float(distance.mean())


def chamfer(a: trimesh.Trimesh, b: trimesh.Trimesh) -> float:
    """Symmetric mean surface-to-surface distance (NOCS units)."""
    return _surface_distance(a, b) + _surface_distance(b, a)


@pytest.mark.parametrize("category", CATEGORIES)
def test_draws_vary_in_shape_and_params(category):
    assets = draws(category)
    distances = [chamfer(a.mesh, b.mesh) for a, b in zip(assets[:5], assets[1:6])]
    assert min(distances) > 0.004, distances
    assert np.mean(distances) > 0.015, distances
    values = np.array([[a.params[k] for k in sorted(a.params)] for a in assets])
    assert np.all(np.ptp(values, axis=0) > 0.0), "every parameter varies between draws"


@pytest.mark.parametrize("category", CATEGORIES)
def test_same_seed_same_asset(category):
    first = sample_procedural_asset(category, np.random.default_rng(7), "a")
    again = sample_procedural_asset(category, np.random.default_rng(7), "a")
    other = sample_procedural_asset(category, np.random.default_rng(8), "a")
    assert first.params == again.params != other.params
    assert first.mesh.vertices.tobytes() == again.mesh.vertices.tobytes()
    assert first.mesh.faces.tobytes() == again.mesh.faces.tobytes()
    assert first.part_labels.tobytes() == again.part_labels.tobytes()


@pytest.mark.parametrize("category", CATEGORIES)
def test_mean_params_build_a_valid_asset(category):
    mean = FAMILIES[category].mean_params()
    assert sorted(mean) == sorted(draws(category)[0].params)
    asset = make_procedural_asset(category, mean, f"{category}-mean")
    assert asset.mesh.is_watertight and asset.mesh.volume > 0.0
    assert asset.params == mean
