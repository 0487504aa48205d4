"""The one rigid-transform utility used everywhere (4x4 homogeneous matrices, float64).

Naming: ``a_to_b`` maps coordinates expressed in frame a into frame b, ``p_b = a_to_b @ p_a``.
Quaternions follow PyBullet/scipy order (x, y, z, w).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

#: OpenCV camera (x right, y down, z forward) <-> OpenGL camera (x right, y up, z backward).
#: The matrix is its own inverse; it is applied at the pyrender boundary only (simgen.render).
OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])


def make_transform(rotation: np.ndarray | None = None, translation: np.ndarray | None = None) -> np.ndarray:
    """(4, 4) transform from a (3, 3) rotation and a (3,) translation (identity by default)."""
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = rotation
    if translation is not None:
        T[:3, 3] = translation
    return T


def from_pos_quat(position, quat_xyzw) -> np.ndarray:
    """(4, 4) transform from a position (3,) and a quaternion (x, y, z, w)."""
    return make_transform(Rotation.from_quat(np.asarray(quat_xyzw, dtype=float)).as_matrix(), position)


def to_pos_quat(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) and quaternion (x, y, z, w) of a (4, 4) rigid transform."""
    return T[:3, 3].copy(), Rotation.from_matrix(T[:3, :3]).as_quat()


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a (4, 4) rigid transform."""
    R = T[:3, :3]
    return make_transform(R.T, -R.T @ T[:3, 3])


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (N, 3) points; keeps the input dtype."""
    return (points @ T[:3, :3].T + T[:3, 3]).astype(points.dtype, copy=False)


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """OpenCV camera-to-world transform of a camera at ``eye`` looking at ``target``.

    The camera z axis points at the target, x to the right and y down in the image, with the
    world ``up`` direction pointing up in the image.
    """
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking straight along up: pick any horizontal x
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_transform(np.stack([x, y, z], axis=1), eye)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniformly distributed (3, 3) rotation matrix."""
    return Rotation.random(rng=rng).as_matrix()


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about the unit ``axis``."""
    axis = np.asarray(axis, float)
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()
