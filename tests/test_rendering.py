"""Renderer: depth against geometry, handle visibility, amodal counts, TinyRenderer agreement."""

import numpy as np
import pytest
import trimesh

from simgen.assets.families import sample_procedural_asset
from simgen.camera import Intrinsics
from simgen.placement import NOCS_UP_TO_WORLD_UP
from simgen.recipe import TableConfig
from simgen.render import DepthRenderer
from simgen.render_tiny import TinyDepthRenderer
from simgen.scene import Scene, SceneObject
from simgen.transforms import look_at, make_transform, rotation_about

K = Intrinsics(320, 240, 295.0, 295.0, 160.3, 121.7)


@pytest.fixture(scope="module")
def renderer():
    r = DepthRenderer(K, TableConfig())
    yield r
    r.close()


@pytest.fixture(scope="module")
def mug():
    return sample_procedural_asset("mug", np.random.default_rng(2), "mug-r")


def _standing(asset, x=0.0, y=0.0, yaw=0.0):
    R = rotation_about(np.array([0, 0, 1.0]), yaw) @ NOCS_UP_TO_WORLD_UP
    lowest = (np.asarray(asset.mesh.vertices) * asset.metric_scale @ R.T)[:, 2].min()
    return make_transform(R, [x, y, -lowest])


def test_table_depth_is_exact_z_depth(renderer):
    # Camera 0.8 m straight above the table: every table pixel has z-depth 0.8 (not ray length).
    cam = look_at(np.array([0, 0, 0.8]), np.zeros(3), up=np.array([0, 1.0, 0]))
    view = renderer.render(Scene(0, []), cam)
    assert np.allclose(view.depth[20:220, 20:300], 0.8, atol=2e-5)
    assert not view.instance_ids.any()


@pytest.mark.parametrize("axis", [0, 1])
@pytest.mark.parametrize("edge_px, covered", [(-0.3, True), (0.3, False)])
def test_pixel_centres_follow_opencv(renderer, axis, edge_px, covered):
    """The ray of integer pixel (u, v) passes through ((u - cx) / fx, (v - cy) / fy, 1).

    A plane whose edge lies 0.3 px to one side or the other of that ray decides coverage,
    which catches the half-pixel offset between OpenGL and OpenCV pixel centres.
    """
    from simgen.assets.base import Asset

    u, v = 160, 121  # K has cx = 160.3, cy = 121.7
    lo = np.array([-0.5, -0.5])
    lo[axis] = ((u, v)[axis] - (K.cx, K.cy)[axis] + edge_px) / (K.fx, K.fy)[axis]
    corners = [[lo[0], lo[1], 1], [lo[0] + 1, lo[1], 1], [lo[0] + 1, lo[1] + 1, 1], [lo[0], lo[1] + 1, 1]]
    quad = trimesh.Trimesh(corners, [[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]], process=False)
    asset = Asset("can", f"quad{axis}{edge_px}", quad, np.zeros(4, np.int8), 1.0, {}, "test")
    cam = look_at(np.array([0, 0, 3.0]), np.array([0, 0, 2.0]))
    view = renderer.render(Scene(0, [SceneObject(1, asset, cam)]), cam)  # quad given in the camera frame
    step = np.array([0, 0])
    step[1 - axis] = 1  # (row, col) offset to the next pixel along the tested axis
    assert (view.instance_ids[v, u] == 1) == covered
    assert view.instance_ids[v + step[0], u + step[1]] == 1
    assert view.instance_ids[v - step[0], u - step[1]] == 0


def test_handle_visibility_follows_the_view(renderer, mug):
    # NOCS +x is the handle; NOCS->world maps +x to world +x when yaw = 0.
    scene = Scene(0, [SceneObject(1, mug, _standing(mug))])
    toward_handle = look_at(np.array([0.5, 0, 0.15]), np.array([0, 0, 0.05]))
    away = look_at(np.array([-0.5, 0, 0.15]), np.array([0, 0, 0.05]))
    handle_px_front = np.count_nonzero(renderer.render(scene, toward_handle).part_ids == 1)
    handle_px_back = np.count_nonzero(renderer.render(scene, away).part_ids == 1)
    assert handle_px_front > 100
    assert handle_px_back < 20  # below the handle-visible threshold


def test_amodal_counts(renderer, mug):
    can = sample_procedural_asset("can", np.random.default_rng(0), "can-r")
    scene = Scene(0, [SceneObject(1, mug, _standing(mug, x=0.0)), SceneObject(2, can, _standing(can, x=0.2, y=0.04))])
    cam = look_at(np.array([0.6, 0.0, 0.2]), np.array([0, 0, 0.05]))  # the can hides part of the mug
    view = renderer.render(scene, cam, amodal=True)
    visible_mug = np.count_nonzero(view.instance_ids == 1)
    visible_can = np.count_nonzero(view.instance_ids == 2)
    # the front object is unoccluded (up to a pixel or two of rasterisation ties at its rim)
    assert abs(view.amodal_pixels[2] - visible_can) <= 0.005 * view.amodal_pixels[2]
    assert 0 < visible_mug < view.amodal_pixels[1], "the back object is partly hidden"


def test_tiny_renderer_agrees_with_pyrender(renderer, mug):
    tiny = TinyDepthRenderer(K, TableConfig())
    try:
        scene = Scene(0, [SceneObject(1, mug, _standing(mug, 0.05, -0.03, 0.7))])
        cam = look_at(np.array([0.5, 0.3, 0.45]), np.array([0.02, 0, 0.03]))
        a, b = renderer.render(scene, cam), tiny.render(scene, cam)
        both = (a.instance_ids == 1) & (b.instance_ids == 1)
        assert both.sum() > 0.9 * (a.instance_ids == 1).sum()
        # TinyRenderer interpolates depth its own way: ~1 mm apart on curved surfaces, not more
        assert np.median(np.abs(a.depth[both] - b.depth[both])) < 2e-3
    finally:
        tiny.close()
