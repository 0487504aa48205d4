"""Grasp sets from shapes: what a parallel-jaw gripper of 8 cm stroke can and cannot pinch."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from envs_fixtures import box, cylinder, normalised, ring_bowl

from selfsrpe.envs.grasp_sets import (GraspSet, GraspSetConfig, antipodal_alignment, densify, make_grasp_set,
                                      unsigned_normals)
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


def test_densify_adds_midpoints_within_a_surface_but_not_across_gaps():
    grid = np.stack(np.meshgrid(np.arange(5) * 0.01, np.arange(5) * 0.01, [0.0], indexing="ij"), -1).reshape(-1, 3)
    points = np.concatenate([grid, grid + [0.0, 0.0, 0.1]])  # two plates 10 cm apart, samples 1 cm apart
    dense = densify(points, 4, 2.5)
    np.testing.assert_array_equal(dense[:len(points)], points)
    mids = dense[len(points):]
    assert len(mids) > len(points)
    assert np.all(np.isclose(mids[:, 2], 0.0) | np.isclose(mids[:, 2], 0.1))  # nothing between the plates
    assert np.any(np.all(np.isclose(mids, [0.005, 0.0, 0.0]), axis=1))
    assert len(densify(points, 0, 2.5)) == len(points)


def test_sparse_shapes_get_grasps_that_clear_the_surface_between_samples():
    """Samples a centimetre apart: a finger (1 cm thick) can sit between them yet inside the
    surface; the dense test rejects such grasps, the sparse-only one (no densifying) does not."""
    shape, scale = normalised(cylinder(0.045, 0.12, 900, np.random.default_rng(5)))
    surface = densify(shape * scale, 8, 3.0)
    surface = densify(surface, 4, 3.0)  # about four times denser than the samples

    def hits(config):
        grasps = make_grasp_set(shape, scale, "can", config=config)
        assert len(grasps) > 0
        return sum(FRANKA_LIKE.points_inside((surface - p[:3, 3]) @ p[:3, :3], w).any()
                   for p, w in zip(grasps.poses, grasps.widths))

    sparse = GraspSetConfig(shape_points=128, collision_points=128, densify_neighbours=0, min_antipodal=None)
    assert hits(sparse) > 0
    assert hits(dataclasses.replace(sparse, densify_neighbours=4)) < hits(sparse)


def test_extra_directions_add_grasps_along_them():
    shape, scale = normalised(cylinder(0.03, 0.12, 1500, np.random.default_rng(3)))
    direction = np.array([0.0, -1.0, 1.0]) / np.sqrt(2.0)  # not one of the 14 fixed directions

    def along(grasps):
        return int(np.isclose(grasps.poses[:, :3, 2] @ direction, 1.0, atol=1e-6).sum())

    unfiltered = GraspSetConfig(min_antipodal=None)
    assert along(make_grasp_set(shape, scale, "can", config=unfiltered)) == 0
    assert along(make_grasp_set(shape, scale, "can", config=unfiltered, extra_directions=direction[None])) > 0


def test_grasps_far_from_the_centre_are_dropped_on_request():
    """A 30 cm bar, 2 cm thick: pinches along it reach 15 cm from its centre; with
    ``max_centre_distance`` 5 cm exactly those within 5 cm stay; None (the default) keeps all."""
    points = box((0.30, 0.02, 0.02), 4000, np.random.default_rng(3))
    shape, scale = normalised(points)
    every = make_grasp_set(shape, scale, "laptop")
    near = make_grasp_set(shape, scale, "laptop", config=GraspSetConfig(max_centre_distance=0.05))
    centre = (shape.max(0) + shape.min(0)) / 2 * scale
    distance = lambda g: np.linalg.norm(g.poses[:, :3, 3] - centre, axis=1)  # noqa: E731
    assert distance(every).max() > 0.1
    assert 0 < len(near) == int((distance(every) <= 0.05).sum())
    assert distance(near).max() <= 0.05 + 1e-9


def test_unsigned_normals_of_a_plane_and_a_sphere():
    rng = np.random.default_rng(4)
    plane = np.column_stack([rng.uniform(-0.05, 0.05, (400, 2)), np.zeros(400)])
    assert np.all(np.abs(unsigned_normals(plane, 12)[:, 2]) > 0.999)
    sphere = rng.normal(size=(2000, 3))
    sphere /= np.linalg.norm(sphere, axis=1, keepdims=True)
    radial = np.abs(np.sum(unsigned_normals(sphere, 12) * sphere, axis=1))
    assert np.median(radial) > 0.99


def test_antipodal_alignment_is_the_worse_of_the_two_contact_patches():
    # two candidates over 4 points at y = -2, -1.8, 1.9, 2 cm: candidate 0 meets faces square on
    # both sides; candidate 1 meets a 60 degree slope (|n_y| = 0.5) on the +y side
    q = np.zeros((2, 4, 3))
    q[:, :, 1] = [-0.02, -0.018, 0.019, 0.02]
    between = np.ones((2, 4), dtype=bool)
    normal_y = np.array([[1.0, 1.0, 1.0, 1.0], [1.0, 0.2, 0.5, 0.5]])
    result = antipodal_alignment(q, between, normal_y, band=0.005)
    # band 5 mm: the -y patch is points 0 and 1 (mean 0.6 for candidate 1), the +y patch 2 and 3
    np.testing.assert_allclose(result, [1.0, 0.5])
    between[1, 2:] = False  # nothing on the +y side: the extremes are then both on -y, same patch
    assert antipodal_alignment(q, between, normal_y, band=0.005)[1] == pytest.approx(0.6)


def test_sphere_grasps_through_the_centre_are_antipodal_and_off_centre_ones_are_not():
    """Pads closing through a 5 cm ball's centre meet its surface square on; a pinch 1.5 cm beside
    the centre (an x offset, which the camera category gets) meets it at a slope. ``min_antipodal``
    keeps exactly the grasps at or above it."""
    rng = np.random.default_rng(5)
    ball = rng.normal(size=(3000, 3))
    ball = 0.025 * ball / np.linalg.norm(ball, axis=1, keepdims=True)
    shape, scale = normalised(ball)
    config = GraspSetConfig(x_offset_step=0.015, max_x_offsets=3, min_antipodal=None)
    every = make_grasp_set(shape, scale, "camera", config=config)
    assert len(every) and np.all((every.antipodal >= 0) & (every.antipodal <= 1))
    centre = (shape.max(0) + shape.min(0)) / 2 * scale
    closing_line_offset = np.abs(np.einsum("gi,gi->g", every.poses[:, :3, 3] - centre, every.poses[:, :3, 0]))
    offset_along_y = np.abs(np.einsum("gi,gi->g", every.poses[:, :3, 3] - centre, every.poses[:, :3, 1]))
    through = (closing_line_offset < 0.003) & (offset_along_y < 0.003)
    assert through.any() and (~through).any()
    assert np.median(every.antipodal[through]) > 0.85 > np.median(every.antipodal[~through])
    square = make_grasp_set(shape, scale, "camera", config=dataclasses.replace(config, min_antipodal=0.85))
    assert 0 < len(square) == int((every.antipodal >= 0.85).sum())
    assert np.all(square.antipodal >= 0.85)
    default = make_grasp_set(shape, scale, "camera", config=dataclasses.replace(config, min_antipodal=0.8))
    assert len(default) == int((every.antipodal >= 0.8).sum()) == len(make_grasp_set(
        shape, scale, "camera", config=GraspSetConfig(x_offset_step=0.015, max_x_offsets=3)))  # 0.8 by default
    # the ranking term, off by default, reorders without dropping
    weighted = make_grasp_set(shape, scale, "camera", config=dataclasses.replace(config, antipodal_weight=1.0))
    assert len(weighted) == len(every)
    assert np.corrcoef(weighted.quality, weighted.antipodal)[0, 1] > np.corrcoef(every.quality, every.antipodal)[0, 1]


def test_up_limit_generates_exactly_the_grasps_that_pass_it():
    """With ``up`` and ``max_approach_up`` the set holds the same poses as the full set's grasps
    whose approach z . up is within the limit (their quality order may differ: support is
    normalised over what is generated)."""
    shape, scale = normalised(cylinder(0.03, 0.12, 1500, np.random.default_rng(3)))
    up = np.array([0.3, 0.9, 0.1]) / np.linalg.norm([0.3, 0.9, 0.1])
    every = make_grasp_set(shape, scale, "can")
    limited = make_grasp_set(shape, scale, "can", up=up, max_approach_up=-0.7)
    assert 0 < len(limited) < len(every)
    assert np.all(limited.poses[:, :3, 2] @ up <= -0.7)
    key = lambda g: sorted(map(tuple, np.round(g.poses.reshape(len(g), -1), 6)))  # noqa: E731
    kept = every.poses[:, :3, 2] @ up <= -0.7
    assert key(limited) == sorted(map(tuple, np.round(every.poses[kept].reshape(int(kept.sum()), -1), 6)))
    assert len(make_grasp_set(shape, scale, "can", up=up, max_approach_up=-1.5)) == 0
