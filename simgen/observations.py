"""Per-instance observations cut out of a view: what a trainer is allowed to read.

From a (noisy) depth image and a (noisy) instance mask: for each instance with at least
``min_visible_pixels`` valid pixels, a partial point cloud of ``points_per_instance`` points
drawn from its visible pixels (with replacement only when there are fewer pixels than points),
in the OpenCV camera frame (metres), with normals estimated from the depth points (unit, facing
the camera) and the visible pixel count.

The draw is stable: every pixel of the view gets one random priority and an instance keeps its
``points_per_instance`` lowest-priority pixels, so a pixel that joins or leaves an instance's mask
changes at most one of its points instead of redrawing the whole cloud. With a colour image, each
point also carries the colour of its pixel; the draw is the same with or without colour.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d

from simgen.camera import backproject


@dataclasses.dataclass
class InstanceObservation:
    """One visible instance in one view (camera frame, metres)."""

    instance_id: int
    category: str
    points: np.ndarray  # (N0, 3) float32
    normals: np.ndarray  # (N0, 3) float32, unit, pointing toward the camera
    visible_pixels: int
    bbox_2d: np.ndarray  # (4,) int32: u_min, v_min, u_max, v_max of the mask
    colours: np.ndarray | None = None  # (N0, 3) uint8 sRGB of each point's pixel, when given an image


def estimate_normals(points: np.ndarray, neighbours: int = 16) -> np.ndarray:
    """(N, 3) float32 unit normals of camera-frame points, oriented toward the camera origin."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=min(neighbours, len(points))))
    normals = np.asarray(cloud.normals, dtype=np.float32)
    flip = np.einsum("ij,ij->i", normals, points) > 0  # must face the viewer at the origin
    normals[flip] *= -1
    return normals


def stable_pixel_draw(priorities: np.ndarray, count: int) -> np.ndarray:
    """(count,) indices into ``priorities`` (one per visible pixel): the ``count`` lowest, in order.

    With fewer pixels than ``count`` every pixel is taken and the priority order repeats
    (the draw "with replacement"). Adding or removing one pixel changes at most one index of a
    draw without repetition.
    """
    if len(priorities) > count:  # the count lowest in O(n), then only those sorted
        lowest = np.argpartition(priorities, count - 1)[:count]
        return lowest[np.argsort(priorities[lowest], kind="stable")]
    order = np.argsort(priorities, kind="stable")
    return order[np.arange(count) % len(order)]


def extract_instances(
    depth: np.ndarray,
    instance_ids: np.ndarray,
    K: np.ndarray,
    categories: dict[int, str],
    points_per_instance: int,
    min_visible_pixels: int,
    rng: np.random.Generator,
    rgb: np.ndarray | None = None,
) -> list[InstanceObservation]:
    """Observations of every sufficiently visible instance, in increasing instance id.

    Args:
        depth: (H, W) float32 z-depth, metres, 0 = no return.
        instance_ids: (H, W) int32 mask image (0 = background).
        K: (3, 3) intrinsics.
        categories: instance id -> category of the instances in the scene.
        rng: the view's point-draw generator; exactly one (H, W) uniform draw is taken from it,
            whatever the masks hold.
        rgb: optional (H, W, 3) uint8 colour image on the same pixel grid: each point gets its
            pixel's colour (``InstanceObservation.colours``).
    """
    priority = rng.random(depth.shape)
    valid = depth > 0
    out = []
    for inst in sorted(categories):
        rows, cols = np.nonzero((instance_ids == inst) & valid)
        if len(rows) < min_visible_pixels:
            continue
        pick = stable_pixel_draw(priority[rows, cols], points_per_instance)
        points = backproject(depth, K, rows[pick], cols[pick])
        out.append(
            InstanceObservation(
                instance_id=int(inst),
                category=categories[inst],
                points=points,
                normals=estimate_normals(points),
                visible_pixels=int(len(rows)),
                bbox_2d=np.array([cols.min(), rows.min(), cols.max(), rows.max()], dtype=np.int32),
                colours=None if rgb is None else np.ascontiguousarray(rgb[rows[pick], cols[pick]], dtype=np.uint8),
            )
        )
    return out
