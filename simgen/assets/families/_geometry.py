"""Construction helpers shared by the procedural families, built on manifold3d.

Units are metres throughout. 2-D cross-sections live in a plane with coordinates (X, Y); for a
surface of revolution X is the radius and Y the height, and ``revolve_y`` turns the profile about
the y axis of the object frame (y up). Every solid is a manifold3d ``Manifold``, so booleans of
closed solids stay closed; ``to_trimesh`` converts the final solid, and ``union_labelled`` keeps
track of which input solid each output face came from.
"""

from __future__ import annotations

from collections.abc import Sequence

import manifold3d as mf
import numpy as np
import trimesh

from simgen.assets.base import PART_BODY, AssetError

#: Segments around a surface of revolution or a cylinder (visual quality vs face budget).
REVOLVE_SEGMENTS = 48
#: Arc segments per 90 degrees of a rounded 2-D corner.
CORNER_SEGMENTS = 4

#: manifold3d revolves and extrudes along Z; this rotation takes Z to the object's up axis y:
#: (x, y, z) -> (x, z, -y), so a profile's height (or an extrusion's length) becomes y.
Z_TO_Y_UP = ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, -1.0, 0.0, 0.0))


def polygon(points: np.ndarray | Sequence[Sequence[float]]) -> mf.CrossSection:
    """Cross-section bounded by one counter-clockwise (N, 2) contour, metres."""
    return mf.CrossSection([np.asarray(points, dtype=np.float64)])


def rounded_polygon(corners: np.ndarray | Sequence[Sequence[float]], radii: Sequence[float],
                    segments_per_quarter: int = CORNER_SEGMENTS) -> np.ndarray:
    """Closed polygon with its corners replaced by tangent circular arcs.

    Args:
        corners: (N, 2) vertices of a simple polygon, metres.
        radii: (N,) fillet radius per vertex, metres; 0 keeps the corner sharp. Works for convex
            and concave corners alike; each radius must leave room on both adjacent edges.
        segments_per_quarter: arc segments per 90 degrees of turning.

    Returns:
        (M, 2) vertices of the rounded polygon, same orientation as ``corners``.
    """
    corners = np.asarray(corners, dtype=np.float64)
    out = []
    for i, (corner, radius) in enumerate(zip(corners, radii)):
        if radius <= 0.0:
            out.append(corner[None])
            continue
        to_prev = _unit(corners[i - 1] - corner)
        to_next = _unit(corners[(i + 1) % len(corners)] - corner)
        half = 0.5 * np.arccos(np.clip(np.dot(to_prev, to_next), -1.0, 1.0))
        centre = corner + _unit(to_prev + to_next) * radius / np.sin(half)
        start = corner + to_prev * radius / np.tan(half) - centre
        stop = corner + to_next * radius / np.tan(half) - centre
        a0 = np.arctan2(start[1], start[0])
        turn = (np.arctan2(stop[1], stop[0]) - a0 + np.pi) % (2.0 * np.pi) - np.pi  # signed
        steps = max(1, int(np.ceil(abs(turn) / (np.pi / 2) * segments_per_quarter)))
        angles = a0 + turn * np.linspace(0.0, 1.0, steps + 1)
        out.append(centre + radius * np.stack([np.cos(angles), np.sin(angles)], axis=1))
    return np.vstack(out)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def mirrored_profile(half: np.ndarray | Sequence[Sequence[float]]) -> mf.CrossSection:
    """Cross-section symmetric about X = 0 from a profile given for X >= 0.

    ``half`` is an (N, 2) polyline of (radius, height) points from the axis at the bottom,
    outwards, up and back to the axis at the top; it is closed through its mirror image, so 2-D
    offsets of the result see no artificial edge on the axis.
    """
    half = np.asarray(half, dtype=np.float64)
    mirror = half[::-1] * np.array([-1.0, 1.0])
    return polygon(np.vstack([half, mirror[mirror[:, 0] < 0.0]]))


def half_plane_above(y: float, extent: float = 10.0) -> mf.CrossSection:
    """The square region {Y >= y} clipped to |X|, Y - y <= ``extent`` metres."""
    return polygon([[-extent, y], [extent, y], [extent, y + extent], [-extent, y + extent]])


def revolve_y(section: mf.CrossSection) -> mf.Manifold:
    """Solid of revolution about the object's y axis of the X >= 0 part of a (radius, height) section."""
    return mf.Manifold.revolve(section, REVOLVE_SEGMENTS).transform(Z_TO_Y_UP)


def tube(path: np.ndarray, tangents: np.ndarray, radius: float, sides: int) -> mf.Manifold:
    """Closed circular tube of ``radius`` swept along a planar path in the z = 0 plane.

    Args:
        path: (N, 3) centreline points, metres, all with z = 0.
        tangents: (N, 3) unit tangents of the centreline at those points (the path must be
            smooth: each ring is built perpendicular to its tangent).
        radius: tube radius, metres; must be below the path's smallest radius of curvature.
        sides: vertices per ring.

    Returns:
        The tube with flat end caps, outward-facing triangles.
    """
    normals = np.stack([-tangents[:, 1], tangents[:, 0], np.zeros(len(path))], axis=1)
    angles = 2.0 * np.pi * np.arange(sides) / sides
    offsets = np.cos(angles)[None, :, None] * normals[:, None, :] + np.sin(angles)[None, :, None] * [0.0, 0.0, 1.0]
    rings = (path[:, None, :] + radius * offsets).reshape(-1, 3)
    vertices = np.vstack([rings, path[0], path[-1]])

    around = np.arange(sides)
    ring_start = sides * np.arange(len(path) - 1)[:, None]
    a, b = ring_start + around, ring_start + (around + 1) % sides  # (N - 1, sides) each
    c, d = a + sides, b + sides
    walls = np.concatenate([np.stack([a, b, d], -1), np.stack([a, d, c], -1)]).reshape(-1, 3)
    first_centre, last_centre, last_ring = len(rings), len(rings) + 1, sides * (len(path) - 1)
    start_cap = np.stack([np.full(sides, first_centre), (around + 1) % sides, around], -1)
    end_cap = np.stack([np.full(sides, last_centre), last_ring + around, last_ring + (around + 1) % sides], -1)
    faces = np.vstack([walls, start_cap, end_cap])

    solid = mf.Manifold(mf.Mesh64(vert_properties=np.ascontiguousarray(vertices, dtype=np.float64),
                                  tri_verts=np.ascontiguousarray(faces, dtype=np.uint64)))
    if solid.status() != mf.Error.NoError or solid.volume() <= 0.0:
        raise AssetError(f"procedural tube: not a closed outward-facing solid ({solid.status()})")
    return solid


def to_trimesh(solid: mf.Manifold) -> trimesh.Trimesh:
    """The solid as a trimesh (vertices as computed, no reprocessing, so output is reproducible)."""
    return _as_trimesh(solid.to_mesh64())


def _as_trimesh(mesh: mf.Mesh64) -> trimesh.Trimesh:
    return trimesh.Trimesh(vertices=np.asarray(mesh.vert_properties)[:, :3],
                           faces=np.asarray(mesh.tri_verts, dtype=np.int64), process=False)


def union_labelled(parts: Sequence[tuple[mf.Manifold, int]]) -> tuple[trimesh.Trimesh, np.ndarray]:
    """Union of labelled solids, and the (F,) int8 label of the solid each output face lies on.

    The label is exact: manifold3d records for every output triangle the input mesh it came
    from, so faces of the union are never labelled by a neighbouring part.
    """
    originals = [solid.as_original() for solid, _ in parts]
    label_of_id = {solid.original_id(): label for solid, (_, label) in zip(originals, parts)}
    result = mf.Manifold.batch_boolean(originals, mf.OpType.Add).to_mesh64()
    run_starts = np.asarray(result.run_index, dtype=np.int64) // 3  # triVerts offsets -> triangles
    run_labels = np.array([label_of_id[int(i)] for i in np.asarray(result.run_original_id)], dtype=np.int8)
    return _as_trimesh(result), np.repeat(run_labels, np.diff(run_starts))


def body_labels(mesh: trimesh.Trimesh) -> np.ndarray:
    """(F,) int8 labels marking every face of ``mesh`` as the body part."""
    return np.full(len(mesh.faces), PART_BODY, dtype=np.int8)
