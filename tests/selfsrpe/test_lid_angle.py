"""Lid angle (selfsrpe.registration.lid_angle): a laptop's lid turned about its hinge to the cloud."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from selfsrpe.estimators.base import InstanceEstimate
from selfsrpe.geometry.transforms import axis_angle_to_matrix
from selfsrpe.registration.lid_angle import find_hinge, fit_lid_angle, turn_lid
from simgen.assets.library import category_prior

CAMERA_TO_WORLD_ROTATION = np.array([[1.0, 0.0, 0.0], [0.0, -0.5, -np.sqrt(0.75)], [0.0, np.sqrt(0.75), -0.5]]).T
# a camera 60 degrees above the table's plane, looking along world +y and down; OpenCV axes


def visible(points: np.ndarray, cell: float = 0.004, depth_tolerance: float = 0.01) -> np.ndarray:
    """The camera-frame points (N, 3) a z-buffer of ``cell``-radian pixels keeps (nearest within tolerance)."""
    pixels = np.floor(points[:, :2] / points[:, 2:3] / cell).astype(np.int64)
    _, key = np.unique(pixels, axis=0, return_inverse=True)
    nearest = np.full(key.max() + 1, np.inf)
    np.minimum.at(nearest, key, points[:, 2])
    return points[points[:, 2] <= nearest[key] + depth_tolerance]


def laptop_view(turn_deg: float, seed: int = 0):
    """(prior (M, 3), true posed points (M, 3), observed cloud (N, 3), estimate of the prior at the
    true pose shifted by 1 cm): a laptop standing on a table, its lid ``turn_deg`` from the prior's."""
    prior = category_prior("laptop", 1024).astype(np.float64)
    truth = turn_lid(prior, find_hinge(prior), turn_deg)
    nocs_to_world = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), np.radians(160.0)) @ axis_angle_to_matrix(
        np.array([1.0, 0.0, 0.0]), np.radians(90.0))  # NOCS y up, the screen towards the camera
    rotation = CAMERA_TO_WORLD_ROTATION.T @ nocs_to_world
    scale, translation = 0.4, np.array([0.02, -0.01, 0.75])
    posed = scale * truth @ rotation.T + translation
    rng = np.random.default_rng(seed)
    cloud = visible(posed)
    cloud = cloud + cloud / np.linalg.norm(cloud, axis=1, keepdims=True) * rng.normal(0.0, 0.004, (len(cloud), 1))
    extent = np.ptp(prior, axis=0)
    estimate = InstanceEstimate(instance_id=3, category="laptop", rotation=rotation,
                                translation=translation + rotation @ np.array([0.0, 0.0, 0.01]), scale=scale,
                                size=extent / np.linalg.norm(extent), shape=prior.copy(), posed_shape=prior.copy())
    return prior, posed, cloud, estimate


def posed_box(e: InstanceEstimate) -> np.ndarray:
    return e.scale * e.box_shape.astype(np.float64) @ e.rotation.T + e.translation


@pytest.mark.parametrize("turn_deg", [-30.0, 25.0])
def test_a_lid_at_another_angle_is_turned_to_the_cloud(turn_deg):
    prior, truth, cloud, estimate = laptop_view(turn_deg)
    fitted = fit_lid_angle(estimate, cloud)
    before = np.percentile(cKDTree(posed_box(estimate)).query(truth)[0], 90)
    after = np.percentile(cKDTree(posed_box(fitted)).query(truth)[0], 90)
    assert before > 0.04 and after < 0.012, (before, after)
    np.testing.assert_allclose(fitted.rotation, estimate.rotation)
    # the box shape is back in the NOCS convention and the reconstruction moved with it
    low, high = fitted.box_shape.min(0), fitted.box_shape.max(0)
    np.testing.assert_allclose((low + high) / 2, 0.0, atol=1e-6)
    assert np.linalg.norm(high - low) == pytest.approx(1.0, abs=1e-5)
    np.testing.assert_allclose(fitted.size, (high - low) / np.linalg.norm(high - low), atol=1e-6)
    reconstruction = fitted.scale * fitted.shape.astype(np.float64) @ fitted.rotation.T + fitted.translation
    np.testing.assert_allclose(reconstruction, posed_box(fitted), atol=1e-5)


def test_a_cloud_that_shows_no_lid_leaves_the_estimate_alone():
    prior, truth, cloud, estimate = laptop_view(25.0)
    hinge = find_hinge(prior)
    base_only = truth[~hinge.lid]
    assert fit_lid_angle(estimate, base_only) is estimate
    assert fit_lid_angle(estimate, cloud[:5]) is estimate  # too few points


def test_categories_without_a_hinge_are_left_alone():
    _, _, cloud, estimate = laptop_view(25.0)
    mug = InstanceEstimate(instance_id=3, category="mug", rotation=estimate.rotation, translation=estimate.translation,
                           scale=estimate.scale, size=estimate.size, shape=estimate.shape)
    assert fit_lid_angle(mug, cloud) is mug


def test_the_lid_angle_is_a_network_setting(tmp_path):
    from selfsrpe.estimators.network import load_network_estimator_config
    from selfsrpe.model.config import ModelConfig

    assert ModelConfig().lid_angle is False
    path = tmp_path / "lid.yaml"
    path.write_text("lid_angle: true\n")
    assert load_network_estimator_config(path).lid_angle is True
