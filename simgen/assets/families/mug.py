"""Procedural mugs: an open, hollow, slightly tapered cup with a tube handle.

Frame (metres, before NOCS normalisation): y up, the base on the plane y = 0 and the opening at
the top (y = height); the cup is a surface of revolution about the y axis; the handle lies in the
z = 0 plane and points toward +x. Faces of the handle carry PART_HANDLE, all others PART_BODY.

Parameters (metres unless noted; ranges are those ``sample_params`` draws from):

- ``height``            0.08 - 0.12, base to rim.
- ``radius``            0.035 - 0.050, outer radius at the rim.
- ``bottom_radius``     outer radius at the base, ``radius`` x (0.88 - 1.04) (tapered or flared).
- ``wall_thickness``    0.003 - 0.006, measured perpendicular to the wall.
- ``bottom_thickness``  0.005 - 0.012, solid floor below the cavity.
- ``base_fillet``       0.002 - 0.008, radius of the rounded outer bottom edge.
- ``handle_radius``     0.004 - 0.0065, radius of the handle's round cross-section.
- ``handle_span``       vertical distance between the handle's upper and lower centrelines,
                        55 - 100 % of what fits between the rim clearance and the base fillet.
- ``handle_center_y``   height of the handle's middle, anywhere the span fits.
- ``handle_reach``      0.020 - 0.035, from the body's outer wall to the outside of the handle.
- ``handle_squareness`` 0 - 1 (unitless): 0 is a round handle (largest corner radius), 1 a
                        squared D-shaped one (corner radius 35 % of the largest).
"""

from __future__ import annotations

import manifold3d as mf
import numpy as np
import trimesh

from simgen.assets.base import PART_BODY, PART_HANDLE
from simgen.assets.families import _geometry as geo
from simgen.assets.families._sampling import UnitCubeFamily, lerp

#: Gap between the rim and the top of the handle tube, metres.
RIM_CLEARANCE = 0.006
#: Gap between the base fillet and the bottom of the handle tube, metres.
BASE_CLEARANCE = 0.002
#: Radius of the fillet between the cavity floor and the inner wall, metres.
INNER_FILLET = 0.003
#: Rim rounding radius as a fraction of the wall thickness (< 0.5 keeps the rim's top flat part).
RIM_ROUNDING = 0.45
#: The smallest handle corner radius, in handle radii (keeps the swept tube free of self-overlap).
MIN_CORNER_RADII = 1.5
#: Corner radius of a fully squared handle, as a fraction of the largest that fits.
SQUARE_CORNER = 0.35
HANDLE_SIDES = 14
HANDLE_ARC_SEGMENTS = 8


class MugFamily(UnitCubeFamily):
    """Mugs with round to D-shaped handles; see the module docstring for frame and parameters."""

    category = "mug"
    unit_names = ("height", "radius", "taper", "wall", "bottom", "fillet", "handle_radius",
                  "handle_span", "handle_center", "handle_reach", "handle_squareness")

    def params_from_unit(self, unit: dict[str, float]) -> dict[str, float]:
        height = lerp(0.08, 0.12, unit["height"])
        radius = lerp(0.035, 0.050, unit["radius"])
        base_fillet = lerp(0.002, 0.008, unit["fillet"])
        handle_radius = lerp(0.004, 0.0065, unit["handle_radius"])
        lowest = base_fillet + BASE_CLEARANCE + handle_radius
        highest = height - RIM_CLEARANCE - handle_radius
        span = lerp(0.55, 1.0, unit["handle_span"]) * (highest - lowest)
        return {
            "height": height,
            "radius": radius,
            "bottom_radius": radius * lerp(0.88, 1.04, unit["taper"]),
            "wall_thickness": lerp(0.003, 0.006, unit["wall"]),
            "bottom_thickness": lerp(0.005, 0.012, unit["bottom"]),
            "base_fillet": base_fillet,
            "handle_radius": handle_radius,
            "handle_span": span,
            "handle_center_y": lerp(lowest + span / 2, highest - span / 2, unit["handle_center"]),
            "handle_reach": lerp(0.020, 0.035, unit["handle_reach"]),
            "handle_squareness": lerp(0.0, 1.0, unit["handle_squareness"]),
        }

    def build(self, params: dict[str, float]) -> tuple[trimesh.Trimesh, np.ndarray]:
        """Metric mug (y up, handle toward +x) and per-face labels (handle vs body)."""
        body = revolve_cup(params)
        handle = geo.tube(*handle_centreline(params), params["handle_radius"], HANDLE_SIDES)
        return geo.union_labelled([(body, PART_BODY), (handle, PART_HANDLE)])


def outer_radius(params: dict[str, float], y: float) -> float:
    """Outer wall radius at height ``y`` (metres), ignoring the base fillet and the rim rounding."""
    return params["bottom_radius"] + _slope(params) * y


def revolve_cup(params: dict[str, float]) -> mf.Manifold:
    """The open cup (tapered wall, flat floor, rounded rim and edges) revolved about y."""
    return geo.revolve_y(geo.polygon(cup_profile(params)))


def cup_profile(params: dict[str, float]) -> np.ndarray:
    """(N, 2) counter-clockwise (radius, height) outline of the cup wall and floor, metres.

    Runs along the base from the axis, up the outer wall, over the rim, down the inner wall
    (parallel to the outer one at ``wall_thickness``) and back to the axis along the floor.
    """
    height, floor = params["height"], params["bottom_thickness"]
    wall = params["wall_thickness"] * np.hypot(1.0, _slope(params))  # horizontal thickness
    corners = [[0.0, 0.0], [params["bottom_radius"], 0.0], [params["radius"], height],
               [params["radius"] - wall, height], [outer_radius(params, floor) - wall, floor], [0.0, floor]]
    rim = RIM_ROUNDING * params["wall_thickness"]
    return geo.rounded_polygon(corners, [0.0, params["base_fillet"], rim, rim, INNER_FILLET, 0.0])


def _slope(params: dict[str, float]) -> float:
    """Outward radius change of the wall per metre of height."""
    return (params["radius"] - params["bottom_radius"]) / params["height"]


def handle_centreline(params: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) points and unit tangents of the handle's centreline in the z = 0 plane, metres.

    The centreline leaves the wall horizontally at mid-wall at the upper attachment, runs out to
    +x, turns down through a rounded corner, runs vertically, and turns back into the wall at
    the lower attachment: a rounded rectangle whose corner radius sets round vs D-shaped. The
    ends stay inside the wall (beyond the inner surface), so the union shows no stub in the cavity.
    """
    tube_radius = params["handle_radius"]
    y_mid = params["handle_center_y"]
    y_top, y_bottom = y_mid + params["handle_span"] / 2, y_mid - params["handle_span"] / 2
    half_wall = 0.5 * params["wall_thickness"] * np.hypot(1.0, _slope(params))  # horizontal
    x_top = outer_radius(params, y_top) - half_wall
    x_bottom = outer_radius(params, y_bottom) - half_wall
    x_out = outer_radius(params, y_mid) + params["handle_reach"] - tube_radius
    largest = min(params["handle_span"] / 2, x_out - max(x_top, x_bottom))
    corner = max(MIN_CORNER_RADII * tube_radius, largest * lerp(1.0, SQUARE_CORNER, params["handle_squareness"]))

    upper = _arc((x_out - corner, y_top - corner), corner, np.pi / 2, 0.0)
    lower = _arc((x_out - corner, y_bottom + corner), corner, 0.0, -np.pi / 2)
    points = np.vstack([[[x_top, y_top], [x_out - corner, y_top]], upper[0],
                        [[x_out, y_bottom + corner]], lower[0], [[x_bottom, y_bottom]]])
    tangents = np.vstack([[[1.0, 0.0], [1.0, 0.0]], upper[1], [[0.0, -1.0]], lower[1], [[-1.0, 0.0]]])
    keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-9])
    return _in_plane(points[keep]), _in_plane(tangents[keep])


def _arc(centre: tuple[float, float], radius: float, start: float, stop: float) -> tuple[np.ndarray, np.ndarray]:
    """(points, tangents) of a clockwise arc from angle ``start`` to ``stop`` (radians)."""
    angles = np.linspace(start, stop, HANDLE_ARC_SEGMENTS + 1)
    points = np.asarray(centre) + radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    tangents = np.stack([np.sin(angles), -np.cos(angles)], axis=1)
    return points, tangents


def _in_plane(xy: np.ndarray) -> np.ndarray:
    """(N, 2) -> (N, 3) with z = 0."""
    return np.hstack([xy, np.zeros((len(xy), 1))])
