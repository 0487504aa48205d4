"""The handle of a user mug, found from its geometry, so that its visibility can be measured.

A mug in the NOCS frame (y up, handle toward +x; DESIGN.md) is a cup, a solid of revolution
about a vertical axis, plus a handle that sticks out of the cup toward +x. Procedural mugs know
their handle faces exactly (``simgen.assets.families.mug``); a user mesh does not, so
``detect_mug_handle`` labels the faces that lie outside the cup's radial profile:

1. Axis: vertical, at z = the centre of the mesh's z extent and x = ``x_min + z_extent / 2``.
   The handle is narrower than the cup, so the cup alone sets the z extent and the -x side.
2. Cup profile ``r_cup(y)``: the cup's outer radius at each height, read from the -x half of the
   mesh, which the handle never reaches: at each of ``PROFILE_HEIGHTS`` heights, the largest
   distance from the axis of the mesh edges (wholly in the -x half) crossing that height. Edges
   give the exact outer wall of a faceted revolution even where it has no vertex at that height.
3. Excess of a face: distance of its centroid from the axis minus ``r_cup`` at its height
   (NOCS units, i.e. a fraction of the bounding-box diagonal). Cup faces have excess <= 0 up to
   the profile's sampling error; the handle's are positive.
4. Handle: faces with excess above ``grow_margin`` that are connected, through edges shared with
   such faces, to a *seed*: a face protruding more than ``seed_margin`` and lying toward +x
   (within 60 degrees). A cup, a can or a bowl has no seed, so nothing is labelled.

Measured on 60 procedural mugs (their exact labels as reference): face labels agree 99.6 % on
average (worst mug 98.1 %), by area 99.98 %; 0.4 % of the handle's area is missed on average
(worst 2 %: junction faces lying within ``grow_margin`` of the cup); no cup face is labelled
handle. With vertex noise of sigma 0.001 / 0.003 (about 0.2 / 0.5 mm) faces agree 99.4 / 98.9 %.
Rendered (30 mugs x 6 views, 640 x 480), the per-view handle visibility decision (>= 20 handle
pixels) agreed with the exact labels in 180 of 180 views, handle pixel counts within -2 %.
Cans, bowls, bottles and mugs without their handle get no handle face, also with noise.
Assumptions: the mug is upright in the NOCS frame with its handle within about 35 degrees of
+x, and the handle does not reach beyond the cup's diameter in z.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from simgen.assets.base import PART_BODY, PART_HANDLE

#: Heights at which the cup profile is sampled, over the mesh's y extent.
PROFILE_HEIGHTS = 256
#: A seed face protrudes this far beyond the cup (NOCS units: about 6 mm on a 0.15 m mug; real
#: handles reach 15 mm or more out of the wall).
SEED_MARGIN = 0.04
#: A handle face lies at least this far outside the cup (NOCS units: about 0.6 mm on a 0.15 m
#: mug): above the profile's sampling error (<= 0.0015 on procedural mugs) and scan noise.
GROW_MARGIN = 0.004
#: Seeds lie toward +x: their direction from the axis is within 60 degrees of +x.
SEED_COS_ANGLE = 0.5


def detect_mug_handle(mesh: trimesh.Trimesh, seed_margin: float = SEED_MARGIN,
                      grow_margin: float = GROW_MARGIN) -> np.ndarray:
    """(F,) int8 part labels of a mug mesh: PART_HANDLE on the handle, PART_BODY elsewhere.

    Args:
        mesh: the mug in the NOCS frame (y up, handle toward +x, unit bounding-box diagonal);
            any triangulation, watertight or not. See the module docstring for the method.
        seed_margin: how far (NOCS units) a face must protrude beyond the cup to start a handle.
        grow_margin: how far (NOCS units) outside the cup a face must lie to belong to a handle.
    """
    excess, toward_x = cup_excess(mesh)
    candidate = excess > grow_margin
    seed = candidate & (excess > seed_margin) & toward_x
    labels = np.full(len(mesh.faces), PART_BODY, dtype=np.int8)
    if not seed.any():
        return labels
    pairs = np.asarray(mesh.face_adjacency).reshape(-1, 2)
    pairs = pairs[candidate[pairs[:, 0]] & candidate[pairs[:, 1]]]
    n = len(mesh.faces)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, component = connected_components(graph, directed=False)
    labels[candidate & np.isin(component, component[seed])] = PART_HANDLE
    return labels


def cup_excess(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Per face: (F,) excess of the centroid's distance from the cup axis over the cup radius at
    its height (NOCS units), and (F,) bool, the centroid lies within 60 degrees of +x."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    axis_x, axis_z = lo[0] + (hi[2] - lo[2]) / 2.0, (lo[2] + hi[2]) / 2.0
    heights = np.linspace(lo[1], hi[1], PROFILE_HEIGHTS)
    profile = _cup_profile(vertices, np.asarray(mesh.edges_unique), axis_x, axis_z, heights)
    known = np.isfinite(profile)
    centres = np.asarray(mesh.triangles_center, dtype=np.float64)
    dx, dz = centres[:, 0] - axis_x, centres[:, 2] - axis_z
    radial = np.hypot(dx, dz)
    if not known.any():  # nothing on the -x side: no cup to measure against
        return np.full(len(centres), -np.inf), np.zeros(len(centres), dtype=bool)
    cup = np.interp(centres[:, 1], heights[known], profile[known])
    return radial - cup, dx > SEED_COS_ANGLE * radial


def _cup_profile(vertices: np.ndarray, edges: np.ndarray, axis_x: float, axis_z: float,
                 heights: np.ndarray) -> np.ndarray:
    """(H,) largest distance from the axis of the -x half's edges crossing each height (-inf: none).

    Every (edge, height) pair with the height inside the edge's y span is evaluated at the
    point of the edge at that height; a dense scan's short edges span few heights each.
    """
    a, b = vertices[edges[:, 0]], vertices[edges[:, 1]]
    back = (a[:, 0] <= axis_x) & (b[:, 0] <= axis_x)
    a, b = a[back], b[back]
    step = (heights[-1] - heights[0]) / (len(heights) - 1) if len(heights) > 1 else 1.0
    y_lo, y_hi = np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1])
    first = np.ceil((y_lo - heights[0]) / step - 1e-9).astype(np.int64)
    last = np.floor((y_hi - heights[0]) / step + 1e-9).astype(np.int64)
    first, last = np.clip(first, 0, len(heights) - 1), np.clip(last, 0, len(heights) - 1)
    count = np.maximum(last - first + 1, 0)
    edge = np.repeat(np.arange(len(a)), count)
    level = first[edge] + (np.arange(len(edge)) - np.repeat(np.cumsum(count) - count, count))
    dy = b[edge, 1] - a[edge, 1]
    t = np.where(np.abs(dy) > 0.0, (heights[level] - a[edge, 1]) / np.where(dy == 0.0, 1.0, dy), 0.0)
    t = np.clip(t, 0.0, 1.0)[:, None]
    point = a[edge] + t * (b[edge] - a[edge])
    profile = np.full(len(heights), -np.inf)
    np.maximum.at(profile, level, np.hypot(point[:, 0] - axis_x, point[:, 2] - axis_z))
    return profile
