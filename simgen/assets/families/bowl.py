"""Procedural bowls: an open, hollow surface of revolution standing on a foot ring.

Frame (metres, before NOCS normalisation): y up, the foot ring on the plane y = 0, the opening
at the top (y = depth); revolution about the y axis. All faces are PART_BODY.

The outer wall is a quarter superellipse from the flat bottom (radius ``bottom_radius``, at the
top of the foot ring) to the rim, with horizontal tangent at the bottom and vertical tangent at
the rim; ``curvature`` is its exponent (near 1: a flared, almost conical bowl; 2: elliptical;
3: a squarer, steep-walled bowl). The inner wall is the outer one offset by ``wall_thickness``.

Parameters (metres unless noted; ranges are those ``sample_params`` draws from):

- ``rim_diameter``    0.12 - 0.22, outer diameter at the rim.
- ``depth``           overall height, rim radius x (0.45 - 0.85).
- ``bottom_radius``   outer radius of the flat bottom, rim radius x (0.30 - 0.55).
- ``curvature``       1.3 - 3.0 (unitless), superellipse exponent of the wall profile.
- ``wall_thickness``  0.003 - 0.006.
- ``foot_height``     0.003 - 0.008, height of the foot ring below the bottom.
- ``foot_radius``     outer radius of the foot ring, bottom radius x (0.70 - 0.95).
- ``foot_width``      0.003 - 0.006, radial width of the foot ring.
"""

from __future__ import annotations

import manifold3d as mf
import numpy as np
import trimesh

from simgen.assets.families import _geometry as geo
from simgen.assets.families._sampling import UnitCubeFamily, lerp

#: Points on the superellipse wall profile.
PROFILE_POINTS = 16


class BowlFamily(UnitCubeFamily):
    """Bowls; see the module docstring for frame and parameters."""

    category = "bowl"
    unit_names = ("rim_diameter", "depth", "bottom_radius", "curvature", "wall",
                  "foot_height", "foot_radius", "foot_width")

    def params_from_unit(self, unit: dict[str, float]) -> dict[str, float]:
        rim_diameter = lerp(0.12, 0.22, unit["rim_diameter"])
        bottom_radius = rim_diameter / 2 * lerp(0.30, 0.55, unit["bottom_radius"])
        return {
            "rim_diameter": rim_diameter,
            "depth": rim_diameter / 2 * lerp(0.45, 0.85, unit["depth"]),
            "bottom_radius": bottom_radius,
            "curvature": lerp(1.3, 3.0, unit["curvature"]),
            "wall_thickness": lerp(0.003, 0.006, unit["wall"]),
            "foot_height": lerp(0.003, 0.008, unit["foot_height"]),
            "foot_radius": bottom_radius * lerp(0.70, 0.95, unit["foot_radius"]),
            "foot_width": lerp(0.003, 0.006, unit["foot_width"]),
        }

    def build(self, params: dict[str, float]) -> tuple[trimesh.Trimesh, np.ndarray]:
        """Metric bowl (y up, opening at +y) and all-body part labels."""
        mesh = geo.to_trimesh(geo.revolve_y(bowl_section(params)))
        return mesh, geo.body_labels(mesh)


def outer_profile(params: dict[str, float], beyond: float) -> np.ndarray:
    """(N, 2) (radius, height) outer wall from the bottom centre to the rim, then straight up
    to ``beyond`` and back to the axis (so the cavity cut from it is open at the top)."""
    rim_radius, bottom_radius = params["rim_diameter"] / 2, params["bottom_radius"]
    floor, top = params["foot_height"], params["depth"]
    exponent = 2.0 / params["curvature"]
    phi = np.linspace(0.0, np.pi / 2, PROFILE_POINTS)
    radius = bottom_radius + (rim_radius - bottom_radius) * np.sin(phi) ** exponent
    height = floor + (top - floor) * (1.0 - np.cos(phi) ** exponent)
    wall = np.stack([radius, height], axis=1)
    return np.vstack([[[0.0, floor]], wall, [[rim_radius, beyond], [0.0, beyond]]])


def bowl_section(params: dict[str, float]) -> mf.CrossSection:
    """Cross-section (symmetric about the axis) of the wall, bottom and foot ring."""
    outer = geo.mirrored_profile(outer_profile(params, beyond=params["depth"] + 0.02))
    cavity = outer.offset(-params["wall_thickness"], mf.JoinType.Miter)
    wall = (outer - geo.half_plane_above(params["depth"])) - cavity
    return (wall + foot_ring(params)).simplify(1e-7)


def foot_ring(params: dict[str, float]) -> mf.CrossSection:
    """The foot ring's two rectangles, reaching halfway into the bottom so they fuse with it."""
    outer, inner = params["foot_radius"], params["foot_radius"] - params["foot_width"]
    top = params["foot_height"] + params["wall_thickness"] / 2
    right = geo.polygon([[inner, 0.0], [outer, 0.0], [outer, top], [inner, top]])
    left = geo.polygon([[-outer, 0.0], [-inner, 0.0], [-inner, top], [-outer, top]])
    return right + left
