"""Lid angle: a laptop's lid turned about its hinge to the observed cloud.

A laptop is the one articulated category: the category prior (``data/*/priors/laptop.npy``) has
its lid open at about 98°, the instances at anything from about 65° to 130°. A fit of the prior
(the shipped network poses the prior, ``ModelConfig.pose_shape: prior``) can place the base, but
not the lid: its top edge is then off by up to 10 cm, and a grasp planned on it closes on air or
runs into the real lid (docs/grasping.md).

``fit_lid_angle`` splits the box shape (``InstanceEstimate.box_shape``, NOCS frame) into the base,
the slab at the bottom of NOCS y, and the lid, the rest; the hinge is the base's top edge on the
lid's side along NOCS z, an axis parallel to NOCS x. The lid is turned about it by each angle of
``angles_deg``, and each turned shape is fitted to the instance's observed cloud, brought into the
NOCS frame by the estimate's pose: ``shift_iterations`` steps of a trimmed, translation-only ICP
(the pose was fitted with the wrong lid, so the base sits off too), then scored by the mean of
the ``trim`` share of smallest nearest-neighbour distances from the observed points to the shape
(one-sided, so a lid the camera did not see cannot be moved by it). Of the angles scoring within
``tolerance`` of the best, the smallest turn wins, so the prior's angle stays when the cloud says
nothing. The turned, shifted shape is renormalised to the NOCS convention (bounding-box centre at
the origin, diagonal 1) and the pose takes the change, so ``scale * rotation @ shape +
translation`` is the turned shape where the fit put it. The rotation is never changed.

On 27 laptops of a tabletop validation set (``data/val2_tabletop``, the shipped network), the
chosen turn correlated 0.93 with the instance's lid angle against the prior's, and the p90
distance from the true surface to the posed shape fell from a median 3.97 to 3.35 cm; without the
translation refit the correlation was 0.47 and the distance 3.96 cm (docs/grasping.md). Ours, not
the paper's; no ground truth is read.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from selfsrpe.estimators.base import InstanceEstimate

#: The categories with a hinge (NOCS x) between a base (bottom of NOCS y) and a lid.
HINGED_CATEGORIES = frozenset({"laptop"})


@dataclasses.dataclass(frozen=True)
class Hinge:
    """A hinged shape split in the NOCS frame: ``lid`` (M,) bool marks the lid's points; the hinge
    axis runs along NOCS x through (y, z) = ``pivot`` (2,)."""

    lid: np.ndarray
    pivot: np.ndarray


def find_hinge(shape: np.ndarray, base_fraction: float = 0.12, min_lid_fraction: float = 0.1) -> Hinge | None:
    """The base / lid split of a NOCS shape (M, 3), or None when there is no clear lid.

    Points within ``base_fraction`` of the shape's NOCS y extent from its bottom are the base; the
    lid is the rest and must hold at least ``min_lid_fraction`` of the points. The pivot is the
    base's top at the end of its z extent nearest to the lid.
    """
    shape = np.asarray(shape, np.float64)
    y = shape[:, 1]
    low, high = float(y.min()), float(y.max())
    if high - low <= 1e-9:
        return None
    base = y <= low + base_fraction * (high - low)
    lid = ~base
    if lid.sum() < min_lid_fraction * len(shape) or base.sum() < min_lid_fraction * len(shape):
        return None
    base_z = shape[base, 2]
    lid_side = float(np.mean(shape[lid, 2])) < float(np.mean(base_z))
    pivot = np.array([float(shape[base, 1].max()), float(base_z.min() if lid_side else base_z.max())])
    return Hinge(lid=lid, pivot=pivot)


def turn_lid(shape: np.ndarray, hinge: Hinge, angle_deg: float) -> np.ndarray:
    """(M, 3) float64 ``shape`` with its lid points turned by ``angle_deg`` about the hinge axis
    (NOCS x through ``hinge.pivot``; positive turns NOCS y towards NOCS z)."""
    out = np.array(shape, dtype=np.float64, copy=True)
    a = np.radians(angle_deg)
    c, s = np.cos(a), np.sin(a)
    yz = out[hinge.lid][:, 1:] - hinge.pivot
    out[hinge.lid, 1] = hinge.pivot[0] + c * yz[:, 0] - s * yz[:, 1]
    out[hinge.lid, 2] = hinge.pivot[1] + s * yz[:, 0] + c * yz[:, 1]
    return out


def fit_turn(shape: np.ndarray, canonical: np.ndarray, trim: float, shift_iterations: int) -> tuple[float, np.ndarray]:
    """(cost, shift): the trimmed mean distance (NOCS units) from ``canonical`` (N, 3) to ``shape``
    (M, 3) moved by ``shift`` (3,), the shift found by ``shift_iterations`` trimmed ICP steps."""
    tree = cKDTree(shape)
    keep = max(1, int(round(trim * len(canonical))))
    shift = np.zeros(3)
    for _ in range(shift_iterations):
        gaps, nearest = tree.query(canonical - shift)
        inliers = np.argpartition(gaps, keep - 1)[:keep]
        shift = shift + ((canonical - shift)[inliers] - shape[nearest[inliers]]).mean(0)
    gaps, _ = tree.query(canonical - shift)
    return float(np.partition(gaps, keep - 1)[:keep].mean()), shift


def lid_angle_fits(estimate: InstanceEstimate, points: np.ndarray, angles_deg: np.ndarray, trim: float = 0.9,
                   shift_iterations: int = 6) -> tuple[Hinge, np.ndarray, np.ndarray] | None:
    """(the box shape's hinge, (A,) costs, (A, 3) NOCS shifts) of each lid angle (module docstring),
    or None without a hinge or with fewer than 10 points.

    points: (N, 3) the instance's observed camera-frame cloud, metres.
    """
    shape = np.asarray(estimate.box_shape, np.float64)
    hinge = find_hinge(shape)
    points = np.asarray(points, np.float64)
    if hinge is None or len(points) < 10:
        return None
    canonical = (points - estimate.translation) @ estimate.rotation / max(estimate.scale, 1e-9)
    fits = [fit_turn(turn_lid(shape, hinge, float(a)), canonical, trim, shift_iterations) for a in angles_deg]
    return hinge, np.array([c for c, _ in fits]), np.array([s for _, s in fits])


def renormalised(estimate: InstanceEstimate, box_shape: np.ndarray, shape: np.ndarray | None) -> InstanceEstimate:
    """``estimate`` with a new box shape (NOCS units of the old pose) brought back to the NOCS
    convention, ``shape`` (the reconstruction, when the box shape is not it) mapped alike, and the
    pose changed so that both stay where they are in the camera frame."""
    low, high = box_shape.min(0), box_shape.max(0)
    centre, diagonal = (low + high) / 2, max(float(np.linalg.norm(high - low)), 1e-12)
    box = ((box_shape - centre) / diagonal).astype(np.float32)
    common = dict(translation=estimate.translation + estimate.scale * estimate.rotation @ centre,
                  scale=estimate.scale * diagonal, size=(high - low) / diagonal)
    if estimate.posed_shape is None:
        return dataclasses.replace(estimate, shape=box, **common)
    return dataclasses.replace(estimate, shape=((shape - centre) / diagonal).astype(np.float32), posed_shape=box,
                               **common)


def fit_lid_angle(estimate: InstanceEstimate, points: np.ndarray,
                  angles_deg: np.ndarray = np.arange(-40.0, 40.01, 2.5), trim: float = 0.9,
                  shift_iterations: int = 6, tolerance: float = 0.01) -> InstanceEstimate:
    """``estimate`` with its lid turned, and its shape shifted, to the observed ``points`` (N, 3),
    camera frame (module docstring); the estimate itself for a category without a hinge, a shape
    without a clear lid, fewer than 10 points, or no turn chosen. The reconstruction (``shape``,
    when ``posed_shape`` is set) gets the same turn about its own hinge and the same shift."""
    if estimate.category not in HINGED_CATEGORIES:
        return estimate
    angles = np.asarray(angles_deg, np.float64)
    fits = lid_angle_fits(estimate, points, angles, trim, shift_iterations)
    if fits is None:
        return estimate
    hinge, costs, shifts = fits
    near_best = np.flatnonzero(costs <= costs.min() * (1.0 + tolerance) + 1e-12)
    pick = int(near_best[np.argmin(np.abs(angles[near_best]))])
    if angles[pick] == 0.0:
        return estimate
    box = np.asarray(estimate.box_shape, np.float64)
    turned_box = turn_lid(box, hinge, float(angles[pick])) + shifts[pick]
    turned_shape = None
    if estimate.posed_shape is not None:
        shape = np.asarray(estimate.shape, np.float64)
        own = find_hinge(shape)
        turned_shape = (shape if own is None else turn_lid(shape, own, float(angles[pick]))) + shifts[pick]
    return renormalised(estimate, turned_box, turned_shape)
