"""Procedural cameras: a rounded box body with a lens, a viewfinder/flash hump and a grip.

Frame (metres, before NOCS normalisation): y up, the body's bottom on the plane y = 0; the
lens axis is along +z and the lens protrudes toward +z from the body's front face (z =
``body_depth``; the back is z = 0); body width along x, centred on x = 0. Seen from behind, as
the photographer holds it, the grip is on the right, which is the -x side; it protrudes toward
+z less than the lens, so the lens front is the front-most part. The hump sits on top, above
the lens. All faces are PART_BODY.

Parameters (metres unless noted; ranges are those ``sample_params`` draws from):

- ``body_width``     0.10 - 0.15.
- ``body_height``    0.06 - 0.10.
- ``body_depth``     0.035 - 0.075.
- ``corner_radius``  0.004 - 0.012, rounding of the body's edges along z.
- ``grip_width``     0.018 - 0.032.
- ``grip_depth``     0.006 - 0.020, protrusion of the grip in front of the body.
- ``grip_height``    body height x (0.70 - 0.92).
- ``mount_radius``   lens mount ring, 0.022 up to what fits between grip, side and top.
- ``mount_length``   0.003 - 0.008, protrusion of the mount ring.
- ``lens_radius``    mount radius minus (0.002 - 0.006).
- ``lens_length``    grip depth + 0.010 up to 0.085, protrusion of the lens barrel.
- ``lens_flare``     1.0 - 1.12 (unitless), front to back radius ratio of the barrel.
- ``lens_x``, ``lens_y``  lens axis position on the front face, anywhere the mount fits.
- ``hump_width``     0.025 - 0.055, at its base.
- ``hump_height``    0.008 - 0.022, above the body top.
- ``hump_depth``     body depth x (0.50 - 0.85), from the front face backwards.
- ``hump_top``       0.45 - 0.8 (unitless), top width over base width (a trapezoid prism).
- ``hump_x``         the hump's centre: above the lens, moved inwards to stay on the flat top.
"""

from __future__ import annotations

import manifold3d as mf
import numpy as np
import trimesh

from simgen.assets.families import _geometry as geo
from simgen.assets.families._sampling import UnitCubeFamily, lerp

#: Clearance between the lens mount and the grip, the body sides and top/bottom, metres.
MARGIN = 0.004
#: How far each attached part reaches into the body, so the union fuses volumes, metres.
EMBED = 0.002
LENS_SEGMENTS = 40


class CameraFamily(UnitCubeFamily):
    """Cameras; see the module docstring for frame and parameters."""

    category = "camera"
    unit_names = ("body_width", "body_height", "body_depth", "corner_radius", "grip_width",
                  "grip_depth", "grip_height", "mount_radius", "mount_length", "lens_inset",
                  "lens_length", "lens_flare", "lens_x", "lens_y", "hump_width", "hump_height",
                  "hump_depth", "hump_top")

    def params_from_unit(self, unit: dict[str, float]) -> dict[str, float]:
        width = lerp(0.10, 0.15, unit["body_width"])
        height = lerp(0.06, 0.10, unit["body_height"])
        depth = lerp(0.035, 0.075, unit["body_depth"])
        corner = lerp(0.004, 0.012, unit["corner_radius"])
        grip_width = lerp(0.018, 0.032, unit["grip_width"])
        grip_depth = lerp(0.006, 0.020, unit["grip_depth"])
        lens_left, lens_right = -width / 2 + grip_width + MARGIN, width / 2 - MARGIN
        largest_mount = min((lens_right - lens_left) / 2, height / 2 - MARGIN)
        mount = lerp(0.022, largest_mount, unit["mount_radius"])
        hump_width = lerp(0.025, 0.055, unit["hump_width"])
        lens_x = lerp(lens_left + mount, lens_right - mount, unit["lens_x"])
        hump_room = width / 2 - corner - hump_width / 2
        return {
            "body_width": width,
            "body_height": height,
            "body_depth": depth,
            "corner_radius": corner,
            "grip_width": grip_width,
            "grip_depth": grip_depth,
            "grip_height": height * lerp(0.70, 0.92, unit["grip_height"]),
            "mount_radius": mount,
            "mount_length": lerp(0.003, 0.008, unit["mount_length"]),
            "lens_radius": mount - lerp(0.002, 0.006, unit["lens_inset"]),
            "lens_length": lerp(grip_depth + 0.010, 0.085, unit["lens_length"]),
            "lens_flare": lerp(1.0, 1.12, unit["lens_flare"]),
            "lens_x": lens_x,
            "lens_y": lerp(mount + MARGIN, height - mount - MARGIN, unit["lens_y"]),
            "hump_width": hump_width,
            "hump_height": lerp(0.008, 0.022, unit["hump_height"]),
            "hump_depth": depth * lerp(0.50, 0.85, unit["hump_depth"]),
            "hump_top": lerp(0.45, 0.8, unit["hump_top"]),
            "hump_x": float(np.clip(lens_x, -hump_room, hump_room)),
        }

    def build(self, params: dict[str, float]) -> tuple[trimesh.Trimesh, np.ndarray]:
        """Metric camera (y up, lens toward +z) and all-body part labels."""
        parts = [body(params), grip(params), hump(params), *lens(params)]
        mesh = geo.to_trimesh(mf.Manifold.batch_boolean(parts, mf.OpType.Add))
        return mesh, geo.body_labels(mesh)


def rounded_rectangle(x0: float, y0: float, x1: float, y1: float, radius: float) -> np.ndarray:
    """(N, 2) counter-clockwise outline of the rectangle [x0, x1] x [y0, y1] with rounded corners."""
    corners = [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
    return geo.rounded_polygon(corners, [radius] * 4)


def body(params: dict[str, float]) -> mf.Manifold:
    """The main box, z in [0, body_depth], its edges along z rounded."""
    half = params["body_width"] / 2
    outline = rounded_rectangle(-half, 0.0, half, params["body_height"], params["corner_radius"])
    return geo.polygon(outline).extrude(params["body_depth"])


def grip(params: dict[str, float]) -> mf.Manifold:
    """Vertical rounded block on the -x side of the front face, from mid-depth to the grip front."""
    x0 = -params["body_width"] / 2 + EMBED
    z0, z1 = params["body_depth"] / 2, params["body_depth"] + params["grip_depth"]
    # Outline in the (x, -z) plane: extruding along its normal and turning that normal to +y
    # (the revolve frame change) gives a prism along y over the (x, z) rectangle.
    outline = rounded_rectangle(x0, -z1, x0 + params["grip_width"], -z0, 0.35 * params["grip_width"])
    y0 = (params["body_height"] - params["grip_height"]) / 2
    prism = geo.polygon(outline).extrude(params["grip_height"]).transform(geo.Z_TO_Y_UP)
    return prism.translate((0.0, y0, 0.0))


def hump(params: dict[str, float]) -> mf.Manifold:
    """Trapezoid prism (viewfinder / flash housing) on top, reaching back from the front face."""
    half_bottom = params["hump_width"] / 2
    half_top = half_bottom * params["hump_top"]
    y0, y1 = params["body_height"] - EMBED, params["body_height"] + params["hump_height"]
    x = params["hump_x"]
    outline = geo.rounded_polygon([[x - half_bottom, y0], [x + half_bottom, y0], [x + half_top, y1],
                                   [x - half_top, y1]], [0.0, 0.0, 0.003, 0.003])
    front = params["body_depth"] - EMBED
    return geo.polygon(outline).extrude(params["hump_depth"]).translate((0.0, 0.0, front - params["hump_depth"]))


def lens(params: dict[str, float]) -> list[mf.Manifold]:
    """Mount ring and (slightly flared) barrel along +z, starting just inside the front face."""
    axis = (params["lens_x"], params["lens_y"], params["body_depth"] - EMBED)
    # The segment count goes positionally: manifold3d 3.x names it ``circular_segments``, 4.x
    # ``quality`` (an int is a segment count in both).
    mount = mf.Manifold.cylinder(params["mount_length"] + EMBED, params["mount_radius"], -1.0, LENS_SEGMENTS)
    barrel = mf.Manifold.cylinder(params["lens_length"] + EMBED, params["lens_radius"],
                                  params["lens_radius"] * params["lens_flare"], LENS_SEGMENTS)
    return [mount.translate(axis), barrel.translate(axis)]
