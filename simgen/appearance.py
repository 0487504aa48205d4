"""Colour: per-instance materials and lights drawn from the recipe, and the shading of a view.

The colour image is shaded from the one rasterised pass that also gives depth and instance ids
(``simgen.render.DepthRenderer``), in the manner of a deferred renderer: the pass gives, per pixel,
the z-depth, the instance id and which static surface (table top, table side, floor) was hit;
the surface normal of an object pixel comes from the clean depth image, its material from the
instance. So the RGB image lies on exactly the pixel grid of depth and masks, and turning colour on
adds no rasterisation pass (on a CPU rasteriser a lit pyrender pass costs 7x the depth pass).

Shading is Lambertian with an ambient term and directional lights (no shadows), in linear RGB;
the image is sRGB-encoded uint8. Materials:

- a base colour drawn in HSV from the recipe's range (global, or the category's own);
- optionally a procedural solid texture evaluated at the pixel's point in the instance's NOCS
  frame, so it sticks to the object in every view: ``stripes`` (bands along a random direction),
  ``checker`` (a 3D checkerboard) or ``noise`` (trilinear value noise on a periodic 8^3 lattice),
  mixing the base colour with a second drawn colour; ``texture_scale`` is in periods per NOCS unit
  (the bounding-box diagonal);
- a user mesh's own colours (``Asset.corner_colours``: its face or vertex colours, or its texture
  sampled at the triangle corners) when it has them and ``use_mesh_colours`` is on, interpolated
  across each triangle (the triangle under a pixel found by casting that pixel's ray).

Every draw comes from the scene's appearance generator ``SeedSequence([seed, index,
APPEARANCE_STREAM])``: a stream of its own, so turning colour on changes neither the layout, the
cameras, the sensor noise nor the point draw. Each object takes the same number of draws whatever
its texture, so changing one object's texture weights does not shift the others' colours.
"""

from __future__ import annotations

import colorsys
import dataclasses

import numpy as np

from simgen.recipe import AppearanceConfig, HSVRange
from simgen.scene import Scene

#: Stream tag of the appearance generator (far above any view index, so it never meets a view's stream).
APPEARANCE_STREAM = 0xC0105
TEXTURES = ("none", "stripes", "checker", "noise")
#: Textures whose second-colour weight is 0 or 1 (no blend).
TWO_COLOUR_TEXTURES = ("stripes", "checker")
#: Side of the periodic value-noise lattice (``noise`` texture).
NOISE_LATTICE = 8

#: Static surface classes the depth pass writes in its third segmentation channel.
SURFACE_NONE, SURFACE_TABLE_TOP, SURFACE_TABLE_SIDE_PX, SURFACE_TABLE_SIDE_NX = 0, 1, 2, 3
SURFACE_TABLE_SIDE_PY, SURFACE_TABLE_SIDE_NY, SURFACE_TABLE_BOTTOM, SURFACE_FLOOR = 4, 5, 6, 7
#: World-frame outward normal of each static surface class (row = class).
SURFACE_NORMALS = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, -1], [0, 0, 1]],
                           dtype=np.float32)


def appearance_rng(seed: int, index: int) -> np.random.Generator:
    """The scene's appearance generator (materials and lights), independent of every other stream."""
    return np.random.default_rng(np.random.SeedSequence([seed, index, APPEARANCE_STREAM]))


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, np.float32)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


#: linear value k / 4095 -> sRGB uint8 (a table: encoding per pixel costs one lookup).
_ENCODE_LEVELS = 4096
_ENCODE = np.round(255 * np.where(np.linspace(0, 1, _ENCODE_LEVELS) <= 0.0031308, 12.92 * np.linspace(0, 1, _ENCODE_LEVELS),
                                  1.055 * np.linspace(0, 1, _ENCODE_LEVELS) ** (1 / 2.4) - 0.055)).astype(np.uint8)


def linear_to_srgb8(c: np.ndarray) -> np.ndarray:
    """uint8 sRGB of linear values (clipped to [0, 1]), same shape."""
    return _ENCODE[np.clip(np.asarray(c, np.float32) * (_ENCODE_LEVELS - 1) + 0.5, 0, _ENCODE_LEVELS - 1).astype(np.int32)]


def _hsv(rng: np.random.Generator, r: HSVRange) -> np.ndarray:
    """(3,) float32 linear RGB of one HSV draw (hue wraps around 1)."""
    h = rng.uniform(*r.hue) % 1.0
    s, v = rng.uniform(*r.saturation), rng.uniform(*r.value)
    return srgb_to_linear(colorsys.hsv_to_rgb(h, s, v))


@dataclasses.dataclass
class Material:
    """One instance's material. Colours are linear RGB (3,) float32 in [0, 1].

    Attributes:
        base, second: the base colour and the texture's second colour.
        texture: one of ``TEXTURES``.
        frequency: texture periods per NOCS unit.
        axis: (3,) unit direction of the stripes, NOCS frame.
        offset: (3,) texture phase, in periods.
        lattice: (8, 8, 8) float32 in [0, 1], the value-noise lattice.
        mesh_colours: use the asset's own ``corner_colours`` (when it has them) instead.
    """

    base: np.ndarray
    second: np.ndarray
    texture: str
    frequency: float
    axis: np.ndarray
    offset: np.ndarray
    lattice: np.ndarray
    mesh_colours: bool


@dataclasses.dataclass
class SceneAppearance:
    """Materials by instance id, static surface colours (linear RGB (3,)) and lights (world frame).

    Attributes:
        light_directions: (L, 3) unit vectors from a surface toward each directional light.
        light_intensities: (L,) irradiance of each light on a surface facing it (1 = full albedo).
        ambient: irradiance every surface receives.
        backdrop: colour of pixels with no return (nothing within the far plane), unlit.
    """

    materials: dict[int, Material]
    table: np.ndarray
    floor: np.ndarray
    backdrop: np.ndarray
    light_directions: np.ndarray
    light_intensities: np.ndarray
    ambient: float


def draw_appearance(config: AppearanceConfig, scene: Scene, rng: np.random.Generator) -> SceneAppearance:
    """Lights, static surface colours and one material per object (in instance order), from ``rng``."""
    lights = config.lights
    n = int(rng.integers(lights.count[0], lights.count[1] + 1))
    elevation = np.radians(rng.uniform(*lights.elevation_deg, size=n))
    azimuth = np.radians(rng.uniform(*lights.azimuth_deg, size=n))
    directions = np.stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)], 1)
    intensities = rng.uniform(*lights.intensity, size=n)
    ambient = float(rng.uniform(*lights.ambient))
    table, floor, backdrop = _hsv(rng, config.table), _hsv(rng, config.floor), _hsv(rng, config.backdrop)
    names = sorted(config.textures)
    weights = np.array([config.textures[k] for k in names], float)
    materials = {}
    for obj in sorted(scene.objects, key=lambda o: o.instance_id):
        hsv = config.categories.get(obj.category, config.objects)
        base, second = _hsv(rng, hsv), _hsv(rng, hsv)
        texture = names[int(rng.choice(len(names), p=weights / weights.sum()))]
        frequency = float(rng.uniform(*config.texture_scale))
        axis = rng.normal(size=3)
        axis /= max(float(np.linalg.norm(axis)), 1e-9)
        offset = rng.random(3)
        lattice = rng.random((NOISE_LATTICE,) * 3).astype(np.float32)
        materials[obj.instance_id] = Material(base, second, texture, frequency, axis.astype(np.float32),
                                              offset.astype(np.float32), lattice, config.use_mesh_colours)
    return SceneAppearance(materials, table, floor, backdrop, directions.astype(np.float32),
                           intensities.astype(np.float32), ambient)


def dot3(p: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(M, 3) points times a (3, J) matrix, float32, without BLAS (whose threads cost more than
    this small product on a busy machine)."""
    return np.einsum("ij,jk->ik", p, np.asarray(m, np.float32))


def texture_mix(material: Material, p_nocs: np.ndarray) -> np.ndarray:
    """(M,) float32 in [0, 1]: weight of the second colour at NOCS points (M, 3) (0 without texture)."""
    q = p_nocs.astype(np.float32) * np.float32(material.frequency) + material.offset
    if material.texture == "stripes":
        return (np.floor(2.0 * dot3(q, material.axis[:, None])[:, 0]) % 2).astype(np.float32)
    if material.texture == "checker":
        return (np.floor(2.0 * q).astype(np.int32).sum(1) & 1).astype(np.float32)
    if material.texture == "noise":
        g = NOISE_LATTICE
        lat = np.pad(material.lattice, ((0, 1),) * 3, mode="wrap").ravel()  # (g+1)^3: corner i+1 needs no modulo
        cell = np.floor(q)
        f = q - cell
        f = f * f * (3 - 2 * f)  # smoothstep: no creases at cell faces
        i = cell.astype(np.int32) % g
        base = (i[:, 0] * (g + 1) + i[:, 1]) * (g + 1) + i[:, 2]
        sx, sy = (g + 1) ** 2, g + 1
        fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]

        def along_z(b):
            lo = lat[b]
            return lo + fz * (lat[b + 1] - lo)

        def along_yz(b):
            lo = along_z(b)
            return lo + fy * (along_z(b + sy) - lo)

        lo = along_yz(base)
        return lo + fx * (along_yz(base + sx) - lo)
    return np.zeros(len(q), np.float32)


def depth_irradiance(depth: np.ndarray, rows: np.ndarray, cols: np.ndarray, fx: float, fy: float, cx: float,
                     cy: float, appearance: SceneAppearance, world_to_cam_rot: np.ndarray) -> np.ndarray:
    """(M,) float32 irradiance (ambient + lights) at pixels (rows, cols) of a z-depth image.

    The surface normal comes from the depth: with z(u, v) and pinhole intrinsics it is
    proportional to (fx z_u, fy z_v, -(z + (u - cx) z_u + (v - cy) z_v)) (facing the camera). Each
    derivative is the smaller (in magnitude) of the forward and backward difference, so a depth
    jump at a silhouette on one side does not bend the normal of the surface at its edge.
    """
    h, w = depth.shape
    padded = np.zeros((h + 2, w + 2), np.float32)  # a border of no return: its jump is never the smaller
    padded[1:-1, 1:-1] = depth
    z_all = padded.ravel()
    flat = rows.astype(np.int32) * np.int32(w + 2) + (cols.astype(np.int32) + np.int32(w + 3))  # (row + 1, col + 1)
    z = z_all[flat]

    def derivative(step: int) -> np.ndarray:
        a = z_all[flat + step] - z
        b = z - z_all[flat - step]
        return np.where(np.abs(b) < np.abs(a), b, a)

    zu, zv = derivative(1), derivative(w + 2)
    nx, ny = np.float32(fx) * zu, np.float32(fy) * zv
    nz = -(z + (cols.astype(np.float32) - np.float32(cx)) * zu + (rows.astype(np.float32) - np.float32(cy)) * zv)
    inverse_norm = 1.0 / np.maximum(np.sqrt(nx * nx + ny * ny + nz * nz), np.float32(1e-12))
    irradiance = np.full(len(z), appearance.ambient, np.float32)
    for d, i in zip((appearance.light_directions @ world_to_cam_rot.T).astype(np.float32), appearance.light_intensities):
        irradiance += np.maximum(nx * d[0] + ny * d[1] + nz * d[2], 0) * (inverse_norm * np.float32(i))
    return irradiance


def pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """uint8 (..., 3) colours as little-endian uint32 (R, G, B, 0), for one-gather image assembly."""
    c = rgb.astype("<u4")
    return c[..., 0] | (c[..., 1] << 8) | (c[..., 2] << 16)


def lambert(albedo: np.ndarray, normals: np.ndarray, appearance: SceneAppearance, world_to_cam_rot: np.ndarray) -> np.ndarray:
    """Linear radiance (..., 3) of surfaces with ``albedo`` (..., 3) and camera-frame ``normals`` (..., 3)."""
    irradiance = np.full(normals.shape[:-1], appearance.ambient, np.float32)
    for d, i in zip((appearance.light_directions @ world_to_cam_rot.T).astype(np.float32), appearance.light_intensities):
        irradiance += i * np.maximum(normals[..., 0] * d[0] + normals[..., 1] * d[1] + normals[..., 2] * d[2], 0)
    return albedo * irradiance[..., None]


def surface_lut(appearance: SceneAppearance, world_to_cam_rot: np.ndarray) -> np.ndarray:
    """(8, 3) uint8 sRGB colour of each static surface class in this view (flat surfaces, directional lights)."""
    albedo = np.stack([appearance.backdrop] + [appearance.table] * 6 + [appearance.floor]).astype(np.float32)
    radiance = lambert(albedo, SURFACE_NORMALS @ world_to_cam_rot.T.astype(np.float32), appearance, world_to_cam_rot)
    radiance[SURFACE_NONE] = appearance.backdrop  # unlit
    return linear_to_srgb8(radiance)

