import numpy as np

from simgen.camera import Intrinsics, backproject, point_map, project, sample_camera_to_world
from simgen.transforms import OPENCV_TO_OPENGL, apply, from_pos_quat, invert, look_at, to_pos_quat


def test_pos_quat_round_trip():
    rng = np.random.default_rng(0)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    T = from_pos_quat([1, 2, 3], q)
    p, q2 = to_pos_quat(T)
    assert np.allclose(p, [1, 2, 3])
    assert np.allclose(from_pos_quat(p, q2), T)


def test_invert():
    T = from_pos_quat([0.1, -0.2, 0.3], [0.2, 0.1, -0.3, 0.9] / np.linalg.norm([0.2, 0.1, -0.3, 0.9]))
    assert np.allclose(invert(T) @ T, np.eye(4))


def test_look_at_points_optical_axis_at_target_with_up_in_image():
    eye, target = np.array([1.0, 0.0, 1.0]), np.zeros(3)
    cam_to_world = look_at(eye, target)
    z_world = cam_to_world[:3, 2]
    assert np.allclose(z_world, -eye / np.linalg.norm(eye))
    # world up must project to image "up", i.e. negative camera y
    up_in_cam = cam_to_world[:3, :3].T @ np.array([0, 0, 1.0])
    assert up_in_cam[1] < 0
    assert np.isclose(np.linalg.det(cam_to_world[:3, :3]), 1.0)


def test_opencv_to_opengl_flips_y_and_z():
    assert np.allclose(OPENCV_TO_OPENGL @ np.array([1, 1, 1, 1]), [1, -1, -1, 1])


def test_backproject_then_project_is_identity():
    K = Intrinsics().matrix
    depth = np.full((480, 640), 0.8, np.float32)
    rows, cols = np.array([0, 240, 479]), np.array([0, 322, 639])
    pts = backproject(depth, K, rows, cols)
    uv = project(pts, K)
    assert np.allclose(uv, np.stack([cols, rows], 1), atol=1e-3)
    assert np.allclose(point_map(depth, K)[rows, cols], pts)


def test_camera_sampling_respects_ranges():
    rng = np.random.default_rng(3)
    for _ in range(50):
        T = sample_camera_to_world(rng, (0.6, 0.9), (np.radians(30), np.radians(60)), (0, 2 * np.pi), 0.0, np.zeros(3))
        eye = T[:3, 3]
        d = np.linalg.norm(eye)
        el = np.degrees(np.arcsin(eye[2] / d))
        assert 0.6 - 1e-9 <= d <= 0.9 + 1e-9 and 30 - 1e-6 <= el <= 60 + 1e-6
        # the optical axis passes through the look-at point (origin) with no jitter
        assert np.allclose(apply(invert(T), np.zeros((1, 3)))[0, :2], 0, atol=1e-9)
