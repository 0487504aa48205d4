"""Procedural laptops: a wedge-shaped base and a lid opened about a hinge along x.

Frame (metres, before NOCS normalisation): y up, the base lying flat on the plane y = 0; the
hinge runs along the x axis at the back of the base (z = 0, the -z side) and the base extends
toward +z from it (its front edge at z = ``depth``); width along x, centred on x = 0. The lid
rises from the hinge at ``opening_angle``, the angle between the base's top and the lid's inner
face (pi/2: upright; more: leaning back toward -z). The shape is a prism along x: a cross-section
in the (z, y) plane extruded over the width. All faces are PART_BODY.

Parameters (metres unless noted; ranges are those ``sample_params`` draws from):

- ``width``                 0.28 - 0.40.
- ``depth``                 width x (0.62 - 0.75), of the base.
- ``base_thickness``        0.012 - 0.024, at the back (hinge side).
- ``base_front_thickness``  base thickness x (0.6 - 1.0).
- ``lid_thickness``         0.004 - 0.008.
- ``lid_depth``             depth x (0.92 - 1.0), hinge to the lid's top edge.
- ``opening_angle``         65 - 130 degrees, in radians.
- ``edge_radius``           (0.25 - 0.45) x the thinner of base front and lid, edge rounding.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh

from simgen.assets.families import _geometry as geo
from simgen.assets.families._sampling import UnitCubeFamily, lerp

#: The lid pivots this fraction of its thickness inside the base's back top edge, so lid and
#: base overlap in a volume (a shared edge alone would not be a manifold union).
HINGE_INSET = 0.5


class LaptopFamily(UnitCubeFamily):
    """Laptops; see the module docstring for frame and parameters."""

    category = "laptop"
    unit_names = ("width", "depth", "base_thickness", "front_ratio", "lid_thickness",
                  "lid_depth", "opening_angle", "edge_radius")

    def params_from_unit(self, unit: dict[str, float]) -> dict[str, float]:
        width = lerp(0.28, 0.40, unit["width"])
        depth = width * lerp(0.62, 0.75, unit["depth"])
        base_thickness = lerp(0.012, 0.024, unit["base_thickness"])
        front = base_thickness * lerp(0.6, 1.0, unit["front_ratio"])
        lid = lerp(0.004, 0.008, unit["lid_thickness"])
        return {
            "width": width,
            "depth": depth,
            "base_thickness": base_thickness,
            "base_front_thickness": front,
            "lid_thickness": lid,
            "lid_depth": depth * lerp(0.92, 1.0, unit["lid_depth"]),
            "opening_angle": math.radians(lerp(65.0, 130.0, unit["opening_angle"])),
            "edge_radius": min(front, lid) * lerp(0.25, 0.45, unit["edge_radius"]),
        }

    def build(self, params: dict[str, float]) -> tuple[trimesh.Trimesh, np.ndarray]:
        """Metric laptop (y up, hinge along x at -z, lid open) and all-body part labels."""
        section = geo.polygon(base_outline(params)) + geo.polygon(lid_outline(params))
        half = params["width"] / 2
        # Section X -> z, section Y -> y, extrusion Z -> -x (then centred): a rotation, det +1.
        to_object = ((0.0, 0.0, -1.0, half), (0.0, 1.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
        mesh = geo.to_trimesh(section.extrude(params["width"]).transform(to_object))
        return mesh, geo.body_labels(mesh)


def base_outline(params: dict[str, float]) -> np.ndarray:
    """(N, 2) counter-clockwise (z, y) outline of the wedge base, hinge at z = 0."""
    corners = [[0.0, 0.0], [params["depth"], 0.0], [params["depth"], params["base_front_thickness"]],
               [0.0, params["base_thickness"]]]
    return geo.rounded_polygon(corners, [params["edge_radius"]] * 4)


def lid_outline(params: dict[str, float]) -> np.ndarray:
    """(N, 2) counter-clockwise (z, y) outline of the lid, turned up by the opening angle."""
    length, thickness = params["lid_depth"], params["lid_thickness"]
    flat = geo.rounded_polygon([[0.0, 0.0], [length, 0.0], [length, thickness], [0.0, thickness]],
                               [params["edge_radius"]] * 4)
    angle = params["opening_angle"]
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    inset = HINGE_INSET * thickness
    pivot = np.array([inset, params["base_thickness"] - inset])
    return flat @ rotation.T + pivot
