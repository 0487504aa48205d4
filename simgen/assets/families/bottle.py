"""Procedural bottles: a closed surface of revolution (body, shoulder, neck, cap).

Frame (metres, before NOCS normalisation): y up, the base on the plane y = 0, the cap at the top
(the narrowest part, neck and cap, is at +y); revolution about the y axis. All faces are
PART_BODY. Bottles are solid: only their outside is seen and simulated.

The shoulder narrows the body radius to the neck radius over ``shoulder_height`` along a blend
of a quarter superellipse with exponent ``shoulder_roundness`` (1: conical, 2: round, 3: square
shoulders) and a cosine S-curve (weight ``shoulder_s_curve``: 0 none, 1 a wine-bottle taper).

Parameters (metres unless noted; ranges are those ``sample_params`` draws from):

- ``height``              0.15 - 0.32, base to top of the cap.
- ``body_radius``         0.025 - 0.045.
- ``base_fillet``         0.002 - 0.006, radius of the rounded bottom edge.
- ``shoulder_height``     height x (0.10 - 0.25).
- ``shoulder_roundness``  1.0 - 3.0 (unitless).
- ``shoulder_s_curve``    0.0 - 1.0 (unitless).
- ``neck_radius``         0.009 - min(0.016, 0.5 body radius).
- ``neck_length``         height x (0.06 - 0.20), shoulder to cap.
- ``cap_height``          0.012 - 0.025.
- ``cap_radius``          neck radius + (0.0008 - 0.003).
"""

from __future__ import annotations

import numpy as np
import trimesh

from simgen.assets.families import _geometry as geo
from simgen.assets.families._sampling import UnitCubeFamily, lerp

SHOULDER_POINTS = 12
#: Rounding of the cap's top edge, as a fraction of the cap radius.
CAP_ROUNDING = 0.15


class BottleFamily(UnitCubeFamily):
    """Bottles; see the module docstring for frame and parameters."""

    category = "bottle"
    unit_names = ("height", "body_radius", "base_fillet", "shoulder_height", "shoulder_roundness",
                  "shoulder_s_curve", "neck_radius", "neck_length", "cap_height", "cap_overhang")

    def params_from_unit(self, unit: dict[str, float]) -> dict[str, float]:
        height = lerp(0.15, 0.32, unit["height"])
        body_radius = lerp(0.025, 0.045, unit["body_radius"])
        neck_radius = lerp(0.009, min(0.016, 0.5 * body_radius), unit["neck_radius"])
        return {
            "height": height,
            "body_radius": body_radius,
            "base_fillet": lerp(0.002, 0.006, unit["base_fillet"]),
            "shoulder_height": height * lerp(0.10, 0.25, unit["shoulder_height"]),
            "shoulder_roundness": lerp(1.0, 3.0, unit["shoulder_roundness"]),
            "shoulder_s_curve": lerp(0.0, 1.0, unit["shoulder_s_curve"]),
            "neck_radius": neck_radius,
            "neck_length": height * lerp(0.06, 0.20, unit["neck_length"]),
            "cap_height": lerp(0.012, 0.025, unit["cap_height"]),
            "cap_radius": neck_radius + lerp(0.0008, 0.003, unit["cap_overhang"]),
        }

    def build(self, params: dict[str, float]) -> tuple[trimesh.Trimesh, np.ndarray]:
        """Metric bottle (y up, cap at +y) and all-body part labels."""
        mesh = geo.to_trimesh(geo.revolve_y(geo.polygon(bottle_profile(params))))
        return mesh, geo.body_labels(mesh)


def shoulder_curve(params: dict[str, float], bottom: float) -> np.ndarray:
    """(SHOULDER_POINTS, 2) (radius, height) points from just above the body to the neck."""
    t = np.linspace(0.0, 1.0, SHOULDER_POINTS + 1)[1:]
    k = params["shoulder_roundness"]
    superellipse = (1.0 - t**k) ** (1.0 / k)
    s_curve = 0.5 * (1.0 + np.cos(np.pi * t))
    w = params["shoulder_s_curve"]
    fraction = (1.0 - w) * superellipse + w * s_curve  # 1 at the body, 0 at the neck
    neck, body = params["neck_radius"], params["body_radius"]
    return np.stack([neck + (body - neck) * fraction, bottom + params["shoulder_height"] * t], axis=1)


def bottle_profile(params: dict[str, float]) -> np.ndarray:
    """(N, 2) counter-clockwise (radius, height) outline, from the base centre round to the cap centre."""
    height, radius = params["height"], params["body_radius"]
    cap_bottom = height - params["cap_height"]
    shoulder_bottom = cap_bottom - params["neck_length"] - params["shoulder_height"]
    shoulder = shoulder_curve(params, shoulder_bottom)
    outline = np.vstack([[[0.0, 0.0], [radius, 0.0], [radius, shoulder_bottom]], shoulder,
                         [[params["neck_radius"], cap_bottom], [params["cap_radius"], cap_bottom],
                          [params["cap_radius"], height], [0.0, height]]])
    radii = np.zeros(len(outline))
    radii[1] = params["base_fillet"]
    radii[-2] = CAP_ROUNDING * params["cap_radius"]
    return geo.rounded_polygon(outline, radii)
