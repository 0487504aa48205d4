"""Level (selfsrpe.registration.level): an upright estimate's vertical NOCS axis made vertical."""

from __future__ import annotations

import numpy as np
import pytest

from selfsrpe.estimators.base import InstanceEstimate
from selfsrpe.geometry.transforms import axis_angle_to_matrix
from selfsrpe.registration.level import level_upright
from selfsrpe.registration.observed_box import fit_boxes_to_view
from simgen.assets.library import category_prior

# a camera 60 degrees above the table's plane, looking along world +y and down; OpenCV axes
CAMERA_TO_WORLD = np.eye(4)
CAMERA_TO_WORLD[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, -0.5, -np.sqrt(0.75)], [0.0, np.sqrt(0.75), -0.5]]).T
CAMERA_TO_WORLD[:3, 3] = [0.0, -0.6, 0.7]
UPRIGHT = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), np.radians(40.0)) @ axis_angle_to_matrix(
    np.array([1.0, 0.0, 0.0]), np.radians(90.0))  # NOCS -> world, NOCS y up


def estimate_at(nocs_to_world: np.ndarray, category: str = "mug") -> InstanceEstimate:
    prior = category_prior(category, 256).astype(np.float64)
    extent = np.ptp(prior, axis=0)
    rotation = CAMERA_TO_WORLD[:3, :3].T @ nocs_to_world
    return InstanceEstimate(instance_id=2, category=category, rotation=rotation, translation=np.array([0.03, 0.02, 0.8]),
                            scale=0.15, size=extent / np.linalg.norm(extent), shape=prior.copy(), posed_shape=prior.copy())


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1) / 2, -1.0, 1.0))))


def world_axis(e: InstanceEstimate, axis: int) -> np.ndarray:
    return CAMERA_TO_WORLD[:3, :3] @ e.rotation[:, axis]


@pytest.mark.parametrize("tilt_axis", [[1.0, 0.0, 0.0], [0.3, 1.0, 0.0]])  # horizontal, world frame
def test_a_tilted_upright_estimate_is_turned_upright_by_its_tilt(tilt_axis):
    tilt = axis_angle_to_matrix(np.asarray(tilt_axis) / np.linalg.norm(tilt_axis), np.radians(8.0))
    estimate = estimate_at(tilt @ UPRIGHT)
    levelled = level_upright(estimate, CAMERA_TO_WORLD)
    np.testing.assert_allclose(world_axis(levelled, 1), [0.0, 0.0, 1.0], atol=1e-9)
    # the smallest turn that does it: the tilt itself, back to the upright pose
    assert angle_deg(levelled.rotation, estimate.rotation) == pytest.approx(8.0, abs=1e-6)
    np.testing.assert_allclose(CAMERA_TO_WORLD[:3, :3] @ levelled.rotation, UPRIGHT, atol=1e-9)
    # about the box centre: position, scale and shapes stay
    np.testing.assert_allclose(levelled.translation, estimate.translation)
    assert levelled.scale == estimate.scale
    np.testing.assert_array_equal(levelled.posed_shape, estimate.posed_shape)
    np.testing.assert_array_equal(levelled.shape, estimate.shape)


def test_an_object_lying_on_its_side_is_levelled_about_the_axis_nearest_to_up():
    lying = axis_angle_to_matrix(np.array([0.0, 1.0, 0.0]), np.radians(5.0)) @ axis_angle_to_matrix(
        np.array([0.0, 1.0, 0.0]), np.radians(90.0))  # NOCS x up, 5 degrees off
    levelled = level_upright(estimate_at(lying), CAMERA_TO_WORLD)
    assert abs(world_axis(levelled, 0) @ [0.0, 0.0, 1.0]) == pytest.approx(1.0, abs=1e-9)
    # an axis pointing down is levelled pointing down, by its tilt alone
    upside_down = axis_angle_to_matrix(np.array([0.0, 1.0, 0.0]), np.radians(6.0)) @ axis_angle_to_matrix(
        np.array([1.0, 0.0, 0.0]), np.radians(-90.0))  # NOCS y down, 6 degrees off
    estimate = estimate_at(upside_down)
    levelled = level_upright(estimate, CAMERA_TO_WORLD)
    np.testing.assert_allclose(world_axis(levelled, 1), [0.0, 0.0, -1.0], atol=1e-9)
    assert angle_deg(levelled.rotation, estimate.rotation) == pytest.approx(6.0, abs=1e-6)


def test_estimates_tilted_beyond_the_limit_or_not_at_all_are_left_alone():
    leaning = estimate_at(axis_angle_to_matrix(np.array([1.0, 0.0, 0.0]), np.radians(20.0)) @ UPRIGHT)
    assert level_upright(leaning, CAMERA_TO_WORLD) is leaning
    assert level_upright(leaning, CAMERA_TO_WORLD, max_tilt_deg=25.0) is not leaning
    upright = estimate_at(UPRIGHT)
    assert level_upright(upright, CAMERA_TO_WORLD) is upright


def test_levelling_runs_first_of_the_box_steps_and_only_when_asked():
    class View:  # the fields fit_boxes_to_view reads
        camera_to_world = CAMERA_TO_WORLD
        instance_ids = np.array([2])
        points = np.zeros((1, 16, 3))

    tilted = estimate_at(axis_angle_to_matrix(np.array([1.0, 0.0, 0.0]), np.radians(6.0)) @ UPRIGHT)
    assert fit_boxes_to_view([tilted], View(), False, ())[0] is tilted
    levelled = fit_boxes_to_view([tilted], View(), False, (), level_upright_deg=15.0)[0]
    np.testing.assert_allclose(world_axis(levelled, 1), [0.0, 0.0, 1.0], atol=1e-9)


def test_the_levelling_is_a_network_setting(tmp_path):
    from simgen.config import ConfigError
    from selfsrpe.estimators.network import load_network_estimator_config
    from selfsrpe.model.config import ModelConfig

    assert ModelConfig().level_upright_deg == 0.0
    path = tmp_path / "level.yaml"
    path.write_text("level_upright_deg: 15\n")
    assert load_network_estimator_config(path).level_upright_deg == 15.0
    path.write_text("level_upright_deg: 60\n")
    with pytest.raises(ConfigError, match="level_upright_deg"):
        load_network_estimator_config(path)
    with pytest.raises(ConfigError, match="level_upright_deg"):
        ModelConfig(level_upright_deg=-1.0)
