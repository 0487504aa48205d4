"""Metric boxes of posed instances (NOCS convention), the common input of the IoUs.

A pose maps the NOCS frame into the camera frame, ``p_cam = s * R @ p_nocs + t``: ``R`` (3, 3)
rotation, ``t`` (3,) metres, ``s`` the bounding-box diagonal in metres; ``size`` is the (3,)
NOCS-frame box extents (norm 1), so the metric box has extents ``s * size``, is centred at ``t``
and oriented by ``R``.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np

#: Corner signs in the order of NOCS ``get_3d_bbox``: (+,+,+), (+,+,-), (-,+,+), (-,+,-), (+,-,+),
#: (+,-,-), (-,-,+), (-,-,-). The legacy IoU depends on this order (it compares corners by index).
NOCS_CORNER_SIGNS = np.array(
    [[1, 1, 1], [1, 1, -1], [-1, 1, 1], [-1, 1, -1], [1, -1, 1], [1, -1, -1], [-1, -1, 1], [-1, -1, -1]], dtype=float)


class BoxPose(Protocol):
    """Anything with a pose and a size: ``InstanceEstimate``, ``InstanceGroundTruth``, ..."""

    rotation: np.ndarray  # (3, 3) NOCS -> camera
    translation: np.ndarray  # (3,) metres, camera frame
    scale: float  # bounding-box diagonal, metres
    size: np.ndarray  # (3,) NOCS extents


def box_corners(scale: float, size: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(8, 3) camera-frame corners (metres) of the metric box ``scale * size`` posed by (R, t).

    Corner order is NOCS ``get_3d_bbox`` (:data:`NOCS_CORNER_SIGNS`).
    """
    local = NOCS_CORNER_SIGNS * (float(scale) * np.asarray(size, dtype=np.float64).reshape(3) / 2.0)
    return local @ np.asarray(R, dtype=np.float64).reshape(3, 3).T + np.asarray(t, dtype=np.float64).reshape(3)


@dataclasses.dataclass(frozen=True)
class BoxArrays:
    """A stack of N poses with sizes (camera frame): what the vectorised IoUs take.

    Attributes:
        scale: (N,) bounding-box diagonals, metres. size: (N, 3) NOCS extents.
        rotation: (N, 3, 3) NOCS -> camera. translation: (N, 3) metres.
    """

    scale: np.ndarray
    size: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray

    @classmethod
    def stack(cls, boxes) -> "BoxArrays":
        """From a sequence of :class:`BoxPose` (e.g. ``InstanceEstimate``, ``InstanceGroundTruth``)."""
        boxes = list(boxes)

        def stacked(name: str, shape: tuple[int, ...]) -> np.ndarray:
            rows = [np.asarray(getattr(b, name), dtype=np.float64).reshape(shape) for b in boxes]
            return np.array(rows).reshape((-1,) + shape)

        return cls(stacked("scale", ()), stacked("size", (3,)), stacked("rotation", (3, 3)),
                   stacked("translation", (3,)))

    @property
    def extents(self) -> np.ndarray:
        """(N, 3) metric box extents ``scale * size``, metres."""
        return self.scale[:, None] * self.size

    def __len__(self) -> int:
        return len(self.scale)

    def take(self, index) -> "BoxArrays":
        return BoxArrays(self.scale[index], self.size[index], self.rotation[index], self.translation[index])


def as_box_arrays(boxes) -> BoxArrays:
    return boxes if isinstance(boxes, BoxArrays) else BoxArrays.stack(boxes)


def all_pairs(P: int, G: int) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.meshgrid(np.arange(P), np.arange(G), indexing="ij")
    return i.ravel(), j.ravel()
