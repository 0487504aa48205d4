"""Pinhole camera model (OpenCV convention) and camera pose sampling around the table.

Camera frame: x right, y down, z forward (OpenCV). Depth images hold z-depth in metres, 0 = no
return. Pixel (u, v) has its centre at integer coordinates (u = column, v = row).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from simgen.transforms import look_at

#: REAL275 intrinsics (640 x 480), the default camera.
REAL275_FX, REAL275_FY, REAL275_CX, REAL275_CY = 591.0125, 590.16775, 322.525, 244.11084


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels for an image of ``width`` x ``height``."""

    width: int = 640
    height: int = 480
    fx: float = REAL275_FX
    fy: float = REAL275_FY
    cx: float = REAL275_CX
    cy: float = REAL275_CY

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) float32 K matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=np.float32)

    @classmethod
    def from_matrix(cls, K: np.ndarray, width: int, height: int) -> "Intrinsics":
        return cls(width, height, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))


def backproject(depth: np.ndarray, K: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Camera-frame points (N, 3) float32, metres, of pixels (rows, cols) of a z-depth image."""
    z = depth[rows, cols].astype(np.float32)
    x = (cols.astype(np.float32) - K[0, 2]) * z / K[0, 0]
    y = (rows.astype(np.float32) - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1)


def point_map(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 camera-frame points of every pixel (zeros where depth is 0)."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    x = (u - K[0, 2]) * depth / K[0, 0]
    y = (v - K[1, 2]) * depth / K[1, 1]
    return np.stack([x, y, depth], axis=-1).astype(np.float32)


def project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel coordinates (N, 2) as (u, v) of camera-frame points (N, 3)."""
    z = points[:, 2:3]
    return (points[:, :2] * np.array([K[0, 0], K[1, 1]]) / z) + np.array([K[0, 2], K[1, 2]])


def sample_camera_to_world(
    rng: np.random.Generator,
    distance: tuple[float, float],
    elevation: tuple[float, float],
    azimuth: tuple[float, float],
    look_at_jitter: float,
    target: np.ndarray,
) -> np.ndarray:
    """Draw an OpenCV camera-to-world (4, 4) pose on a sphere around ``target`` (world frame).

    Args:
        distance: (min, max) metres from the look-at point.
        elevation: (min, max) radians above the table plane.
        azimuth: (min, max) radians about world z, measured from +x.
        look_at_jitter: the look-at point is ``target`` plus a uniform offset in [-j, j]^2 (x, y), metres.
    """
    d = rng.uniform(*distance)
    el = rng.uniform(*elevation)
    az = rng.uniform(*azimuth)
    aim = np.asarray(target, float) + np.r_[rng.uniform(-look_at_jitter, look_at_jitter, 2), 0.0]
    eye = aim + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return look_at(eye, aim)
