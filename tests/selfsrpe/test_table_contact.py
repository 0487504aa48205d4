"""Table contact (selfsrpe.registration.table_contact): upright boxes reach the table z = 0, and the
estimators that apply it (ICP, the shipped network) keep their rotations."""

from __future__ import annotations

import numpy as np
import pytest

from selfsrpe.estimators.base import InstanceEstimate
from selfsrpe.estimators.icp import IcpEstimator
from selfsrpe.geometry.transforms import axis_angle_to_matrix as rotation_about_axis
from selfsrpe.geometry.transforms import axis_angle_to_matrix as axis_angle
from selfsrpe.registration.table_contact import rest_on_table, table_contact_factor, upright_axis
from simgen.dataset.observation_reader import ObservationReader


def cuboid(extent, count: int = 3000, seed: int = 0) -> np.ndarray:
    """Points filling a NOCS-frame box of the given extents (normalised to unit diagonal), centred at 0."""
    extent = np.asarray(extent, float) / np.linalg.norm(extent)
    return ((np.random.default_rng(seed).random((count, 3)) - 0.5) * extent).astype(np.float32)


def camera_looking_down(elevation_deg: float = 40.0, distance: float = 0.8) -> np.ndarray:
    """(4, 4) camera-to-world of an OpenCV camera looking at the world origin from above (world z up)."""
    e = np.radians(elevation_deg)
    eye = distance * np.array([0.0, -np.cos(e), np.sin(e)])
    forward = -eye / np.linalg.norm(eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    T = np.eye(4)
    T[:3, :3] = np.stack([right, down, forward], 1)  # camera axes x right, y down, z forward
    T[:3, 3] = eye
    return T


def posed_heights(e: InstanceEstimate, c2w: np.ndarray) -> np.ndarray:
    shape = e.shape if e.posed_shape is None else e.posed_shape
    cam = e.scale * shape.astype(np.float64) @ e.rotation.T + e.translation
    return cam @ c2w[2, :3] + c2w[2, 3]


def upright_estimate(c2w, bottom: float, yaw_deg: float = 30.0, lying: bool = False, tilt_deg: float = 0.0):
    """An estimate of a box (NOCS extents 0.4 x 1 x 0.4, scale 0.2) whose posed bottom is at height ``bottom``."""
    shape = cuboid([0.4, 1.0, 0.4])
    nocs_to_world = rotation_about_axis([0, 0, 1], np.radians(yaw_deg)) @ rotation_about_axis(
        [1, 0, 0], np.radians(90.0 + tilt_deg))  # NOCS y -> world z (tilted about world x)
    if lying:
        nocs_to_world = nocs_to_world @ rotation_about_axis([0, 0, 1], np.radians(90.0))  # NOCS x vertical
    R = c2w[:3, :3].T @ nocs_to_world
    scale = 0.2
    world_centre = np.array([0.05, 0.02, 0.0])
    lowest = (scale * shape @ nocs_to_world.T)[:, 2].min()
    world_centre[2] = bottom - lowest
    t = c2w[:3, :3].T @ (world_centre - c2w[:3, 3])
    extent = np.ptp(shape, axis=0)
    return InstanceEstimate(instance_id=1, category="can", rotation=R, translation=t, scale=scale,
                            size=extent / np.linalg.norm(extent), shape=shape)


@pytest.mark.parametrize("bottom", [0.02, -0.015])
def test_a_floating_or_sunken_box_is_stretched_to_the_table_and_keeps_its_top(bottom):
    c2w = camera_looking_down()
    before = upright_estimate(c2w, bottom)
    after = rest_on_table(before, c2w)
    h0, h1 = posed_heights(before, c2w), posed_heights(after, c2w)
    assert h1.min() == pytest.approx(0.0, abs=1e-6)
    assert h1.max() == pytest.approx(h0.max(), abs=1e-6)
    np.testing.assert_array_equal(after.rotation, before.rotation)
    # one NOCS frame: the shape keeps a unit bounding-box diagonal and the box is scale * size
    extent = np.ptp(after.shape, axis=0)
    assert np.linalg.norm(extent) == pytest.approx(np.linalg.norm(np.ptp(before.shape, axis=0)), rel=1e-5)
    np.testing.assert_allclose(after.size, extent / np.linalg.norm(extent), atol=1e-6)
    metric_before, metric_after = before.scale * before.size * np.linalg.norm(np.ptp(before.shape, 0)), \
        after.scale * after.size * np.linalg.norm(extent)
    np.testing.assert_allclose(metric_after[[0, 2]], metric_before[[0, 2]], rtol=1e-5)  # width kept
    assert metric_after[1] == pytest.approx(metric_before[1] + bottom, rel=1e-4)  # height takes the gap
    # the horizontal position does not move
    w0 = c2w[:3, :3] @ before.translation + c2w[:3, 3]
    w1 = c2w[:3, :3] @ after.translation + c2w[:3, 3]
    np.testing.assert_allclose(w1[:2], w0[:2], atol=1e-9)


def test_the_vertical_nocs_axis_is_the_one_stretched():
    c2w = camera_looking_down(55.0)
    lying = upright_estimate(c2w, 0.01, lying=True)
    axis, cos_tilt = upright_axis(lying.rotation, c2w)
    assert axis == 0 and cos_tilt == pytest.approx(1.0)
    after = rest_on_table(lying, c2w)
    assert posed_heights(after, c2w).min() == pytest.approx(0.0, abs=1e-6)
    ratio = np.ptp(after.shape, 0) / np.ptp(lying.shape, 0)
    assert ratio[0] > ratio[1] and ratio[1] == pytest.approx(ratio[2])


def test_tilted_stacked_and_flat_objects_are_left_as_they_are():
    c2w = camera_looking_down()
    tilted = upright_estimate(c2w, 0.01, tilt_deg=40.0)
    assert rest_on_table(tilted, c2w) is tilted
    leaning = upright_estimate(c2w, 0.01, tilt_deg=20.0)  # within 25 degrees: it moves
    assert rest_on_table(leaning, c2w) is not leaning
    stacked = upright_estimate(c2w, 0.09)  # on top of a neighbour, 9 cm up
    assert rest_on_table(stacked, c2w) is stacked
    assert table_contact_factor(stacked.shape, stacked.rotation, stacked.translation, stacked.scale, c2w,
                                max_gap=0.10) is not None
    sunk = upright_estimate(c2w, -0.25)  # would be entirely below the table
    assert rest_on_table(sunk, c2w) is sunk


def test_icp_with_table_contact_puts_upright_estimates_on_the_table(clean_dataset):
    reader = ObservationReader(clean_dataset)
    scene = reader.scene(reader.indices[0])
    view, priors = scene.views[0], reader.priors()
    plain = IcpEstimator(num_start_rotations=12, iterations=8, upright_weight=0.5).estimate_view(view, priors, 0, 0)
    touching = IcpEstimator(num_start_rotations=12, iterations=8, upright_weight=0.5,
                            table_contact=True).estimate_view(view, priors, 0, 0)
    c2w = np.asarray(view.camera_to_world, np.float64)
    moved = 0
    for a, b in zip(plain, touching):
        np.testing.assert_array_equal(a.rotation, b.rotation)
        if b is not a and not np.allclose(a.translation, b.translation):
            moved += 1
            assert posed_heights(b, c2w).min() == pytest.approx(0.0, abs=1e-5)
            assert posed_heights(b, c2w).max() == pytest.approx(posed_heights(a, c2w).max(), abs=1e-3)
    assert moved > 0


def cylinder_view(c2w, radius: float, height: float, noise: float, rng, count: int = 4000):
    """Camera-frame points of the camera-facing side and top of an upright cylinder standing at the world
    origin, each moved along its own ray by ``noise`` times its depth (the kinect model's gamma noise)."""
    theta = rng.uniform(0, 2 * np.pi, count)
    z = rng.uniform(0, height, count)
    side = np.stack([radius * np.cos(theta), radius * np.sin(theta), z], 1)
    normal = np.stack([np.cos(theta), np.sin(theta), np.zeros(count)], 1)
    r = radius * np.sqrt(rng.random(count // 4))
    phi = rng.uniform(0, 2 * np.pi, count // 4)
    top = np.stack([r * np.cos(phi), r * np.sin(phi), np.full(count // 4, height)], 1)
    world = np.concatenate([side, top])
    normals = np.concatenate([normal, np.tile([0.0, 0.0, 1.0], (count // 4, 1))])
    eye = c2w[:3, 3]
    facing = ((eye - world) * normals).sum(1) > 0
    cam = (world[facing] - eye) @ c2w[:3, :3]
    return cam * (1.0 + noise * rng.standard_normal(len(cam)))[:, None]


@pytest.mark.parametrize("true_radius", [0.03, 0.045])
def test_the_silhouette_width_recovers_a_cylinders_diameter_through_depth_noise(true_radius):
    """A can-like prior (radius 0.0375, height 0.12) posed at the right place on a cylinder of another
    radius, seen through 3 % depth noise along the rays: the width fit finds the true diameter within 4 %,
    and leaves height, rotation and translation alone."""
    from selfsrpe.registration.silhouette_width import fit_silhouette_width, silhouette_width_ratio

    rng = np.random.default_rng(3)
    c2w = camera_looking_down(45.0)
    points = cylinder_view(c2w, true_radius, 0.12, 0.03, rng)
    theta, y = rng.uniform(0, 2 * np.pi, 6000), rng.uniform(-0.06, 0.06, 6000)
    prior_metric = np.stack([0.0375 * np.cos(theta), y, 0.0375 * np.sin(theta)], 1)  # NOCS y up
    diagonal = np.linalg.norm([0.075, 0.12, 0.075])
    shape = (prior_metric / diagonal).astype(np.float32)
    nocs_to_world = axis_angle(np.array([1.0, 0, 0]), np.pi / 2)
    R = c2w[:3, :3].T @ nocs_to_world
    t = c2w[:3, :3].T @ (np.array([0.0, 0.0, 0.06]) - c2w[:3, 3])
    extent = np.ptp(shape, 0)
    estimate = InstanceEstimate(instance_id=1, category="can", rotation=R, translation=t, scale=diagonal,
                                size=extent / np.linalg.norm(extent), shape=shape)
    ratio = silhouette_width_ratio(estimate, points, c2w)
    assert ratio == pytest.approx(true_radius / 0.0375, rel=0.04)
    fitted = fit_silhouette_width(estimate, points, c2w)
    box = fitted.scale * np.ptp(fitted.shape, 0)  # metric extents of the posed shape
    assert box[0] == pytest.approx(2 * true_radius, rel=0.04) and box[2] == pytest.approx(box[0], rel=0.01)
    assert box[1] == pytest.approx(np.ptp(shape[:, 1]) * diagonal, rel=1e-5)  # height kept
    np.testing.assert_allclose(fitted.size, np.ptp(fitted.shape, 0) / np.linalg.norm(np.ptp(fitted.shape, 0)),
                               atol=1e-6)
    np.testing.assert_array_equal(fitted.rotation, R)
    np.testing.assert_array_equal(fitted.translation, t)
    # lying down, or symmetric only in name: left alone
    lying = InstanceEstimate(instance_id=1, category="can", rotation=R @ axis_angle(np.array([0, 0, 1.0]), np.pi / 2),
                             translation=t, scale=diagonal, size=estimate.size, shape=shape)
    assert fit_silhouette_width(lying, points, c2w) is lying


def test_the_box_steps_are_configurable_and_check_their_categories(tmp_path):
    from selfsrpe.estimators.icp import IcpConfig
    from selfsrpe.model.config import ModelConfig
    from simgen.config import ConfigError

    assert IcpConfig.from_dict({"silhouette_width": ["bottle", "can"]}).silhouette_width == ("bottle", "can")
    with pytest.raises(ConfigError, match="silhouette_width.*mug"):
        IcpConfig.from_dict({"silhouette_width": ["mug"]})
    with pytest.raises(ConfigError, match="silhouette_width.*laptop"):
        ModelConfig(silhouette_width=("laptop",))



def test_across_view_ignores_moves_along_the_rays():
    """A point's coordinate across the view depends on its pixel only: moving it along its own ray (what
    the depth noise does) leaves it unchanged, while the same move across the ray does not."""
    from selfsrpe.registration.silhouette_width import across_view

    rng = np.random.default_rng(5)
    centre = np.array([0.25, -0.05, 0.8])
    points = centre + rng.uniform(-0.05, 0.05, (200, 3))
    direction = np.cross([0.0, -1.0, 0.0], centre)
    direction /= np.linalg.norm(direction)
    moved = points * rng.uniform(0.9, 1.1, (200, 1))  # each point along its own ray
    np.testing.assert_allclose(across_view(moved, centre, direction), across_view(points, centre, direction),
                               atol=1e-12)
    sideways = points + 0.01 * direction
    assert np.all(np.abs(across_view(sideways, centre, direction) - across_view(points, centre, direction)) > 1e-3)
