"""Procedural cans: a closed cylinder with a concave bottom, tapered foot, necked top and rim.

Frame (metres, before NOCS normalisation): y up, the foot on the plane y = 0, the lid at the
top; revolution about the y axis. All faces are PART_BODY. A small ``neck_in`` gives a food tin,
a large one a beverage can.

Parameters (metres unless noted; ranges are those ``sample_params`` draws from):

- ``height``         0.08 - 0.16, foot to rim.
- ``radius``         0.025 - 0.045, radius of the cylindrical wall.
- ``top_radius``     radius of the rim, ``radius`` x (0.82 - 1.0) (necked-in top).
- ``neck_height``    0.004 - 0.016, height of the taper from the wall to the rim.
- ``foot_radius``    radius where the can stands, ``radius`` x (0.85 - 0.96).
- ``foot_height``    0.003 - 0.010, height of the taper from the foot to the wall.
- ``dome_depth``     0.002 - 0.010, how far the concave bottom rises above the foot.
- ``rim_height``     0.0015 - 0.004, vertical lip at the top.
- ``rim_width``      0.0015 - 0.003, radial width of the lip.
- ``lid_recess``     0.002 - 0.005, depth of the lid below the top of the lip.
"""

from __future__ import annotations

import numpy as np
import trimesh

from simgen.assets.families import _geometry as geo
from simgen.assets.families._sampling import UnitCubeFamily, lerp

#: Flat annulus the can stands on, metres (between the foot radius and the dome).
STANDING_RING = 0.002
CURVE_POINTS = 6


class CanFamily(UnitCubeFamily):
    """Cans; see the module docstring for frame and parameters."""

    category = "can"
    unit_names = ("height", "radius", "neck_in", "neck_height", "foot_radius", "foot_height",
                  "dome_depth", "rim_height", "rim_width", "lid_recess")

    def params_from_unit(self, unit: dict[str, float]) -> dict[str, float]:
        radius = lerp(0.025, 0.045, unit["radius"])
        return {
            "height": lerp(0.08, 0.16, unit["height"]),
            "radius": radius,
            "top_radius": radius * lerp(0.82, 1.0, unit["neck_in"]),
            "neck_height": lerp(0.004, 0.016, unit["neck_height"]),
            "foot_radius": radius * lerp(0.85, 0.96, unit["foot_radius"]),
            "foot_height": lerp(0.003, 0.010, unit["foot_height"]),
            "dome_depth": lerp(0.002, 0.010, unit["dome_depth"]),
            "rim_height": lerp(0.0015, 0.004, unit["rim_height"]),
            "rim_width": lerp(0.0015, 0.003, unit["rim_width"]),
            "lid_recess": lerp(0.002, 0.005, unit["lid_recess"]),
        }

    def build(self, params: dict[str, float]) -> tuple[trimesh.Trimesh, np.ndarray]:
        """Metric can (y up) and all-body part labels."""
        mesh = geo.to_trimesh(geo.revolve_y(geo.polygon(can_profile(params))))
        return mesh, geo.body_labels(mesh)


def can_profile(params: dict[str, float]) -> np.ndarray:
    """(N, 2) counter-clockwise (radius, height) outline, from the dome centre round to the lid centre."""
    height, radius, top_radius = params["height"], params["radius"], params["top_radius"]
    rim_bottom = height - params["rim_height"]
    neck_bottom = rim_bottom - params["neck_height"]
    dome_edge = params["foot_radius"] - STANDING_RING
    s = np.linspace(0.0, 1.0, CURVE_POINTS)
    dome = np.stack([dome_edge * s, params["dome_depth"] * (1.0 - s**2)], axis=1)
    t = np.linspace(0.0, 1.0, CURVE_POINTS)
    neck = np.stack([radius + (top_radius - radius) * (1.0 - np.cos(np.pi * t)) / 2,
                     neck_bottom + params["neck_height"] * t], axis=1)
    lip_inner = top_radius - params["rim_width"]
    outline = np.vstack([dome, [[params["foot_radius"], 0.0], [radius, params["foot_height"]]], neck,
                         [[top_radius, height], [lip_inner, height],
                          [lip_inner, height - params["lid_recess"]], [0.0, height - params["lid_recess"]]]])
    lip_round = 0.4 * params["rim_width"]
    radii = np.zeros(len(outline))
    radii[-4:-2] = lip_round  # the two top corners of the lip
    return geo.rounded_polygon(outline, radii)
