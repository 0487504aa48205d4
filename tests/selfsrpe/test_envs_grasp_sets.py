"""Grasp sets from shapes: what a parallel-jaw gripper of 8 cm stroke can and cannot pinch."""

from __future__ import annotations

import numpy as np
import pytest
from envs_fixtures import box, cylinder, normalised, ring_bowl

from selfsrpe.envs.grasp_sets import GraspSet, GraspSetConfig, make_grasp_set
from simgen.envs.gripper_geometry import FRANKA_LIKE


def grasps_of(points: np.ndarray, category: str) -> GraspSet:
    shape, scale = normalised(points)
    return make_grasp_set(shape, scale, category)


def horizontal_distance(grasps: GraspSet) -> np.ndarray:
    """(G,) distance of each TCP from the object's vertical (y) axis, metres."""
    return np.linalg.norm(grasps.poses[:, [0, 2], 3], axis=1)


def test_thin_cylinder_gets_topdown_and_side_grasps():
    grasps = grasps_of(cylinder(0.03, 0.12, 1500, np.random.default_rng(0)), "can")
    approach, closing = grasps.poses[:, :3, 2], grasps.poses[:, :3, 1]
    topdown = approach[:, 1] < -0.99
    side = np.abs(approach[:, 1]) < 0.01
    assert topdown.any() and side.any()
    # A top-down grasp of a can closes across its 6 cm diameter, centred on its axis.
    assert np.all(np.abs(grasps.contact_width[topdown] - 0.06) < 0.006)
    assert np.all(horizontal_distance(grasps)[topdown] < 0.01)
    # Side grasps close horizontally (its 12 cm height does not fit in the stroke).
    assert np.all(np.abs(closing[side, 1]) < 0.75)
    assert np.all(grasps.widths <= FRANKA_LIKE.max_opening + 1e-12)
    assert np.all(grasps.widths >= grasps.contact_width)


def test_wide_bowl_gets_only_rim_pinches():
    radius = 0.10
    grasps = grasps_of(ring_bowl(radius, 0.06, 0.008, 3000, np.random.default_rng(1)), "bowl")
    assert len(grasps) > 0
    distance = horizontal_distance(grasps)
    # Nothing closes across the 20 cm bowl: every TCP sits by the wall, none near the axis.
    assert np.all(distance > 0.05), distance.min()
    assert np.all(grasps.contact_width < FRANKA_LIKE.max_opening)
    rim = (grasps.poses[:, 1, 2] < -0.99) & (np.abs(distance - radius) < 0.02)
    assert rim.sum() >= 4  # top-down pinches of the wall, around the rim
    # The best-quality grasps include a top-down rim pinch (bowls favour top-down).
    assert rim[:10].any()


def test_box_wider_than_stroke_gets_no_across_grasp():
    grasps = grasps_of(box([0.10, 0.05, 0.12], 3000, np.random.default_rng(2)), "camera")
    closing = grasps.poses[:, :3, 1]
    horizontal = np.abs(closing[:, 1]) < 0.5
    # A horizontal closing axis through the box's middle would have to span 10 or 12 cm.
    assert not np.any(horizontal & (horizontal_distance(grasps) < 0.03))
    # The 5 cm height is pinchable from the side.
    assert np.any((np.abs(closing[:, 1]) > 0.99) & (np.abs(grasps.contact_width - 0.05) < 0.006))


def test_grasps_are_collision_free_and_deterministic():
    shape, scale = normalised(cylinder(0.03, 0.12, 1500, np.random.default_rng(3)))
    a, b = make_grasp_set(shape, scale, "can"), make_grasp_set(shape, scale, "can")
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.quality, b.quality)
    points = shape * scale
    for pose, width in zip(a.poses[::7], a.widths[::7]):
        in_grasp = (points - pose[:3, 3]) @ pose[:3, :3]
        assert not FRANKA_LIKE.points_inside(in_grasp, width).any()
        assert np.linalg.det(pose[:3, :3]) == pytest.approx(1.0)
    assert np.all(np.diff(a.quality) <= 0)


def test_empty_or_degenerate_shape_gives_no_grasps():
    assert len(make_grasp_set(np.zeros((0, 3)), 0.1, "can")) == 0
    assert len(make_grasp_set(np.ones((10, 3)), 0.0, "can")) == 0
    # A flat plate (no thickness) met face-on offers nothing between the pads (its corners, met
    # in its plane, are wedges a gripper can pinch).
    plate = np.random.default_rng(4).uniform(-0.5, 0.5, (500, 3)) * [0.2, 0.0, 0.2]
    grasps = make_grasp_set(plate, 1.0, "laptop", config=GraspSetConfig(min_contact_width=0.005))
    assert not np.any(np.abs(grasps.poses[:, 1, 2]) > 0.99)
