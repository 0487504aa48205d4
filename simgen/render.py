"""pyrender adapter: metric z-depth, instance/part ids and (optionally) colour from one offscreen pass.

The scene's OpenCV camera poses are converted to pyrender's OpenGL convention here, and only
here (``OPENCV_TO_OPENGL``). Ids: 0 is background (table, floor, nothing); objects carry their
1-based instance id. Part ids mark the mug handle (``PART_HANDLE``) so that its visibility can be
measured per view. A third segmentation channel names the static surface hit (table top, sides,
floor: ``simgen.appearance.SURFACE_*``), which the colour shading reads.

Render cost: one rasterised pass per view. The amodal pixel count of each object (for the visible
fraction) is not rendered: it is the object's visible pixels plus those pixels inside its projected
box that show another object nearer than the box's far side and whose ray, cast against the
object alone (``open3d.t.geometry.RaycastingScene``, any-hit), hits it behind that occluder. Compared with rendering each
object alone at full resolution (``amodal_method="exact"``, one pass per object) it misses only
the pixels of an object hidden by the table or the floor (an object below the table top) and
pixels whose centre lies on the object's silhouette edge, where ray and rasteriser may disagree:
on 20 tabletop scenes (100 instances) the visible fraction differs by at most 6.2e-5, and 3
instances by one amodal pixel (``scripts/bench_generation.py``, ``render_cost``).
"""

from __future__ import annotations

import dataclasses
import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np
import open3d as o3d
import pyrender
import trimesh

from simgen import appearance as colour
from simgen.assets.base import Asset
from simgen.camera import Intrinsics
from simgen.recipe import TableConfig
from simgen.scene import Scene
from simgen.transforms import OPENCV_TO_OPENGL, invert, make_transform


def table_and_floor(table: TableConfig) -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    """World-frame meshes of the table (top at z = 0) and of the floor below it (rendered only)."""
    table_box = trimesh.creation.box((table.size_x, table.size_y, table.thickness))
    table_box.apply_translation([0, 0, -table.thickness / 2])
    floor = trimesh.creation.box((20.0, 20.0, 0.02))
    floor.apply_translation([0, 0, -table.floor_depth - 0.01])
    return table_box, floor


def static_surfaces(table: TableConfig) -> list[tuple[trimesh.Trimesh, int]]:
    """The table and floor split into faces of one static surface class each (``SURFACE_*``).

    The same triangles as ``table_and_floor`` (so the depth they rasterise is the same), grouped by
    the table face they belong to; the whole floor is one class.
    """
    table_box, floor = table_and_floor(table)
    classes = {(0, 0, 1): colour.SURFACE_TABLE_TOP, (1, 0, 0): colour.SURFACE_TABLE_SIDE_PX,
               (-1, 0, 0): colour.SURFACE_TABLE_SIDE_NX, (0, 1, 0): colour.SURFACE_TABLE_SIDE_PY,
               (0, -1, 0): colour.SURFACE_TABLE_SIDE_NY, (0, 0, -1): colour.SURFACE_TABLE_BOTTOM}
    face_class = np.array([classes[tuple(int(x) for x in np.round(n))] for n in table_box.face_normals])
    out = [(table_box.submesh([np.flatnonzero(face_class == c)], append=True), int(c)) for c in np.unique(face_class)]
    return out + [(floor, colour.SURFACE_FLOOR)]


#: Offscreen renderers made by ``DepthRenderer`` and not yet deleted, in this process.
_live_renderers = 0


def delete_offscreen(renderer: pyrender.OffscreenRenderer) -> None:
    """Delete an offscreen renderer without breaking the others alive in this process.

    pyrender's EGL platform ends ``delete`` with ``eglTerminate`` on the display, which every
    renderer of the process shares: the survivors' next ``eglMakeCurrent`` fails (EGL error
    12296). Under EGL this destroys the renderer's own context and terminates the display only
    when no other renderer of ours is alive (a process that forks workers afterwards, as
    gymnasium's async vector env does, then hands them no half-initialised EGL state).
    """
    global _live_renderers
    _live_renderers = max(0, _live_renderers - 1)
    platform = getattr(renderer, "_platform", None)
    if platform is None or not hasattr(platform, "_egl_context") or _live_renderers == 0:
        renderer.delete()
        return
    from OpenGL.EGL import eglDestroyContext

    platform.make_current()
    renderer._renderer.delete()
    if platform._egl_context is not None:
        eglDestroyContext(platform._egl_display, platform._egl_context)
        platform._egl_context = None
    platform._egl_display = None  # so the platform's __del__ (delete_context) does not terminate it
    renderer._renderer = None
    renderer._platform = None


@dataclasses.dataclass
class RenderedView:
    """One rendered view.

    Attributes:
        depth: (H, W) float32 z-depth in metres, 0 = no return.
        instance_ids: (H, W) int32, 0 = background, else the instance id.
        part_ids: (H, W) uint8 part label of the visible surface (meaningful where instance_ids > 0).
        amodal_pixels: instance id -> pixel count of the instance alone (unoccluded), filled when
            ``render(..., amodal=True)``.
        rgb: (H, W, 3) uint8 sRGB colour image on the same pixel grid, when rendered with an
            appearance; else None.
        surface_ids: (H, W) uint8 static surface class where ``instance_ids`` is 0 (``SURFACE_*``).
    """

    depth: np.ndarray
    instance_ids: np.ndarray
    part_ids: np.ndarray
    amodal_pixels: dict[int, int] = dataclasses.field(default_factory=dict)
    rgb: np.ndarray | None = None
    surface_ids: np.ndarray | None = None


AMODAL_METHODS = ("raycast", "exact")
#: Irradiance steps of the shading tables of flat colours (see ``DepthRenderer._shade``).
SHADE_LEVELS = 4096


class DepthRenderer:
    """Offscreen renderer for one image size; keeps GPU meshes of the assets it has seen."""

    def __init__(self, intrinsics: Intrinsics, table: TableConfig, znear: float = 0.05, zfar: float = 5.0):
        self.intrinsics = intrinsics
        self.znear, self.zfar = znear, zfar
        global _live_renderers
        self._renderer = pyrender.OffscreenRenderer(intrinsics.width, intrinsics.height)
        _live_renderers += 1
        self._asset_meshes: dict[str, list[tuple[pyrender.Mesh, int]]] = {}
        self._static = [(pyrender.Mesh.from_trimesh(m), c) for m, c in static_surfaces(table)]
        self._ray_key = None
        self._ray_scenes: dict[int, o3d.t.geometry.RaycastingScene] = {}

    def close(self) -> None:
        """Free this renderer's GL resources (idempotent); other renderers of the process stay usable."""
        if self._renderer is not None:
            delete_offscreen(self._renderer)
            self._renderer = None

    @property
    def offscreen(self) -> pyrender.OffscreenRenderer:
        """The pyrender offscreen renderer, for other passes of the same image size in this process.

        pyrender's EGL platform cannot delete one of two live renderers without breaking the
        other (both share the default display), so a second pass shares this one.
        """
        return self._renderer

    def _meshes(self, asset: Asset) -> list[tuple[pyrender.Mesh, int]]:
        """Metric pyrender meshes of an asset, one per part label present."""
        cached = self._asset_meshes.get(asset.asset_id)
        if cached is None:
            cached = []
            for part in np.unique(asset.part_labels):
                sub = asset.mesh.submesh([np.flatnonzero(asset.part_labels == part)], append=True)
                sub.apply_scale(asset.metric_scale)
                cached.append((pyrender.Mesh.from_trimesh(sub, smooth=False), int(part)))
            self._asset_meshes[asset.asset_id] = cached
        return cached

    def render(self, scene: Scene, camera_to_world: np.ndarray, amodal: bool = False,
               appearance: "colour.SceneAppearance | None" = None, amodal_method: str = "raycast") -> RenderedView:
        """Render the scene from one OpenCV camera-to-world (4, 4) pose.

        With ``amodal``, each object's unoccluded pixel count for the visible fraction: by ray
        casting (``"raycast"``, see the module docstring) or by rendering each object alone at
        full resolution (``"exact"``, one more pass per object). With an ``appearance`` (materials
        and lights of the scene), the colour image, shaded from the same pass.
        """
        if amodal_method not in AMODAL_METHODS:
            raise ValueError(f"unknown amodal_method {amodal_method!r}; accepted: {', '.join(AMODAL_METHODS)}")
        k = self.intrinsics
        pr_scene = pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[0, 0, 0])
        seg_map = {}
        object_nodes: dict[int, list] = {}
        for mesh, surface in self._static:
            seg_map[pr_scene.add(mesh)] = (0, 0, surface)
        for obj in scene.objects:
            if not 0 < obj.instance_id < 256:
                raise ValueError(f"instance id {obj.instance_id} outside 1..255 cannot be encoded")
            for mesh, part in self._meshes(obj.asset):
                node = pr_scene.add(mesh, pose=obj.nocs_to_world)
                seg_map[node] = (obj.instance_id, part, 0)
                object_nodes.setdefault(obj.instance_id, []).append(node)
        # OpenGL samples pixel (u, v) at (u + 0.5, v + 0.5) from the image corner, OpenCV puts the
        # centre of pixel (u, v) at (u, v): shift the principal point by half a pixel. (This holds
        # for the SEG pass, which rasterises without multisampling; DEPTH_ONLY would not.)
        camera = pyrender.IntrinsicsCamera(k.fx, k.fy, k.cx + 0.5, k.cy + 0.5, znear=self.znear, zfar=self.zfar)
        pr_scene.add(camera, pose=camera_to_world @ OPENCV_TO_OPENGL)
        seg, depth = self._renderer.render(pr_scene, flags=pyrender.RenderFlags.SEG, seg_node_map=seg_map)
        view = RenderedView(
            depth=np.ascontiguousarray(depth, dtype=np.float32),
            instance_ids=seg[..., 0].astype(np.int32),
            part_ids=seg[..., 1].copy(),
            surface_ids=seg[..., 2].copy(),
        )
        if amodal and amodal_method == "exact":
            for inst, nodes in object_nodes.items():
                _, alone = self._renderer.render(
                    pr_scene, flags=pyrender.RenderFlags.SEG, seg_node_map={n: (inst, 0, 0) for n in nodes}
                )
                view.amodal_pixels[inst] = int(np.count_nonzero(alone))
        elif amodal:
            view.amodal_pixels = self._raycast_amodal(scene, camera_to_world, view.instance_ids, view.depth)
        if appearance is not None:
            view.rgb = self._shade(scene, camera_to_world, view, appearance)
        return view

    # -- ray casting: amodal counts and the triangles under pixels ---------------------------------

    def _ray_scene(self, scene: Scene, obj) -> o3d.t.geometry.RaycastingScene:
        """The object alone as a ray-casting scene (world frame), built when first asked for and
        kept while the scene's layout stays the same (across its views)."""
        key = (scene.scene_index, tuple((o.instance_id, o.asset.asset_id, o.nocs_to_world.tobytes()) for o in scene.objects))
        if key != self._ray_key:
            self._ray_scenes, self._ray_key = {}, key
        rs = self._ray_scenes.get(obj.instance_id)
        if rs is None:
            rs = self._ray_scenes[obj.instance_id] = o3d.t.geometry.RaycastingScene()
            rs.add_triangles(o3d.core.Tensor(obj.metric_vertices_world().astype(np.float32)),
                             o3d.core.Tensor(np.asarray(obj.asset.mesh.faces, dtype=np.uint32)))
        return rs

    def _rays(self, camera_to_world: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> o3d.core.Tensor:
        """(M, 6) float32 world-frame rays (origin, direction with unit z in the camera) through pixel centres."""
        k = self.intrinsics
        rays = np.empty((len(rows), 6), np.float32)
        rays[:, :3] = camera_to_world[:3, 3]
        x = (cols - np.float32(k.cx)) * np.float32(1 / k.fx)
        y = (rows - np.float32(k.cy)) * np.float32(1 / k.fy)
        r = camera_to_world[:3, :3].astype(np.float32)
        for j in range(3):
            rays[:, 3 + j] = x * r[j, 0] + y * r[j, 1] + r[j, 2]
        return o3d.core.Tensor(rays)

    def _box(self, obj, world_to_cam: np.ndarray) -> tuple[int, int, int, int, float]:
        """Pixel box (u0, v0, u1, v1), end-exclusive, holding the projection of the object's bounding
        box, and the box's farthest camera z (m): nothing farther can hide the object."""
        k = self.intrinsics
        lo, hi = np.asarray(obj.asset.mesh.bounds) * obj.scale
        corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        cam = (world_to_cam @ obj.nocs_to_world @ corners.T)[:3]
        if np.any(cam[2] <= 1e-6):  # the box reaches behind the camera: search the whole image
            return 0, 0, k.width, k.height, float("inf")
        u, v = k.fx * cam[0] / cam[2] + k.cx, k.fy * cam[1] / cam[2] + k.cy
        u0, v0 = max(int(np.floor(u.min())), 0), max(int(np.floor(v.min())), 0)
        u1, v1 = min(int(np.ceil(u.max())) + 1, k.width), min(int(np.ceil(v.max())) + 1, k.height)
        return u0, v0, max(u0, u1), max(v0, v1), float(cam[2].max())

    def _raycast_amodal(self, scene: Scene, camera_to_world: np.ndarray, ids: np.ndarray,
                        depth: np.ndarray) -> dict[int, int]:
        """Instance id -> unoccluded pixel count: visible pixels + occluded pixels found by rays."""
        world_to_cam = invert(camera_to_world)
        visible = np.bincount(ids.ravel(), minlength=256)
        out = {}
        for obj in scene.objects:
            inst = obj.instance_id
            u0, v0, u1, v1, far = self._box(obj, world_to_cam)
            crop = ids[v0:v1, u0:u1]
            # pixels showing another object nearer than the object's far side (only those can hide it)
            rows, cols = np.nonzero((crop > 0) & (crop != inst) & (depth[v0:v1, u0:u1] < far))
            hidden = 0
            if len(rows):
                hit = self._ray_scene(scene, obj).test_occlusions(self._rays(camera_to_world, rows + v0, cols + u0)).numpy()
                hidden = int(np.count_nonzero(hit))
            out[inst] = int(visible[inst]) + hidden
        return out

    # -- colour -------------------------------------------------------------------------------------

    def _shade(self, scene: Scene, camera_to_world: np.ndarray, view: RenderedView,
               appearance: "colour.SceneAppearance") -> np.ndarray:
        """(H, W, 3) uint8 sRGB image of the view (see ``simgen.appearance``).

        Static surfaces are flat and the lights directional, so each surface class has one colour
        per view (a table lookup); only object pixels are shaded one by one, grouped by instance.
        """
        k = self.intrinsics
        h, w = view.depth.shape
        world_to_cam_rot = camera_to_world[:3, :3].T
        image = np.take(colour.pack_rgb(colour.surface_lut(appearance, world_to_cam_rot)), view.surface_ids)  # (H, W) uint32
        ids = view.instance_ids
        flat = np.flatnonzero(ids.ravel()).astype(np.int32)
        if len(flat):
            pixel_ids = ids.ravel()[flat].astype(np.uint8)
            order = np.argsort(pixel_ids, kind="stable")  # one contiguous run of pixels per instance
            flat, pixel_ids = flat[order], pixel_ids[order]
            rows = flat // np.int32(w)
            cols = flat - rows * np.int32(w)
            irradiance = colour.depth_irradiance(view.depth, rows, cols, k.fx, k.fy, k.cx, k.cy, appearance,
                                                 world_to_cam_rot)
            # A flat colour (and each colour of a two-colour texture) shades through a table of the
            # irradiance quantised to SHADE_LEVELS steps (at most one sRGB code off, in the darkest tones).
            step = max(float(irradiance.max()), 1e-6) / (SHADE_LEVELS - 1)
            level = (irradiance * np.float32(1 / step) + np.float32(0.5)).astype(np.int32)
            ramp = (np.arange(SHADE_LEVELS + 1, dtype=np.float32) * np.float32(step))[:, None]  # +1: rounding up at the top
            image_flat = image.ravel()
            world_to_cam = invert(camera_to_world)
            for obj in scene.objects:
                a, b = np.searchsorted(pixel_ids, [obj.instance_id, obj.instance_id + 1])
                if a == b:
                    continue
                m = appearance.materials[obj.instance_id]
                own = obj.asset.corner_colours if m.mesh_colours else None
                if own is not None:
                    albedo = self._mesh_colours(scene, obj, camera_to_world, rows[a:b], cols[a:b], own, m.base)
                    image_flat[flat[a:b]] = colour.pack_rgb(colour.linear_to_srgb8(albedo * irradiance[a:b, None]))
                    continue
                table = colour.pack_rgb(colour.linear_to_srgb8(ramp * m.base))
                if m.texture == "none":
                    image_flat[flat[a:b]] = table[level[a:b]]
                    continue
                z = view.depth.ravel()[flat[a:b]]
                p_cam = np.stack([(cols[a:b] - np.float32(k.cx)) * np.float32(1 / k.fx) * z,
                                  (rows[a:b] - np.float32(k.cy)) * np.float32(1 / k.fy) * z, z], 1)
                to_cam = world_to_cam @ obj.nocs_to_world
                p_nocs = colour.dot3(p_cam - to_cam[:3, 3].astype(np.float32), to_cam[:3, :3] / obj.scale)
                t = colour.texture_mix(m, p_nocs)
                if m.texture in colour.TWO_COLOUR_TEXTURES:  # t is 0 or 1
                    second = colour.pack_rgb(colour.linear_to_srgb8(ramp * m.second))
                    image_flat[flat[a:b]] = np.where(t > 0.5, second[level[a:b]], table[level[a:b]])
                else:
                    albedo = m.base + t[:, None] * (m.second - m.base)
                    image_flat[flat[a:b]] = colour.pack_rgb(colour.linear_to_srgb8(albedo * irradiance[a:b, None]))
        packed = image.ravel()
        rgb = np.empty((h * w, 3), np.uint8)
        rgb[:, 0], rgb[:, 1], rgb[:, 2] = packed, packed >> 8, packed >> 16  # (uint8 assignment keeps the low byte)
        return rgb.reshape(h, w, 3)

    def _mesh_colours(self, scene, obj, camera_to_world, rows, cols, corner_colours, fallback) -> np.ndarray:
        """(M, 3) linear albedo of an asset's own corner colours under the given pixels (ray cast)."""
        hit = self._ray_scene(scene, obj).cast_rays(self._rays(camera_to_world, rows, cols))
        face = hit["primitive_ids"].numpy().astype(np.int64)
        uv = hit["primitive_uvs"].numpy()
        ok = face < len(corner_colours)  # a miss (a ray grazing the silhouette) has an invalid id
        out = np.broadcast_to(fallback, (len(rows), 3)).astype(np.float32)
        if ok.any():
            c = colour.srgb_to_linear(corner_colours[face[ok]].astype(np.float32) / 255.0)  # (m, 3 corners, 3)
            w = np.stack([1 - uv[ok, 0] - uv[ok, 1], uv[ok, 0], uv[ok, 1]], 1)[:, :, None]
            out[ok] = (c * w).sum(1)
        return out
