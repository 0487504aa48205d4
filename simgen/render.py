"""pyrender adapter: metric z-depth and an instance/part id image in one offscreen pass.

The scene's OpenCV camera poses are converted to pyrender's OpenGL convention here, and only
here (``OPENCV_TO_OPENGL``). Ids: 0 is background (table, floor, nothing); objects carry their
1-based instance id. Part ids mark the mug handle (``PART_HANDLE``) so that its visibility can be
measured per view.
"""

from __future__ import annotations

import dataclasses
import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np
import pyrender
import trimesh

from simgen.assets.base import Asset
from simgen.camera import Intrinsics
from simgen.recipe import TableConfig
from simgen.scene import Scene
from simgen.transforms import OPENCV_TO_OPENGL, make_transform


def table_and_floor(table: TableConfig) -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    """World-frame meshes of the table (top at z = 0) and of the floor below it (rendered only)."""
    table_box = trimesh.creation.box((table.size_x, table.size_y, table.thickness))
    table_box.apply_translation([0, 0, -table.thickness / 2])
    floor = trimesh.creation.box((20.0, 20.0, 0.02))
    floor.apply_translation([0, 0, -table.floor_depth - 0.01])
    return table_box, floor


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
        amodal_pixels: instance id -> pixel count of the instance rendered alone (unoccluded),
            filled when ``render(..., amodal=True)``.
    """

    depth: np.ndarray
    instance_ids: np.ndarray
    part_ids: np.ndarray
    amodal_pixels: dict[int, int] = dataclasses.field(default_factory=dict)


class DepthRenderer:
    """Offscreen renderer for one image size; keeps GPU meshes of the assets it has seen."""

    def __init__(self, intrinsics: Intrinsics, table: TableConfig, znear: float = 0.05, zfar: float = 5.0):
        self.intrinsics = intrinsics
        self.znear, self.zfar = znear, zfar
        global _live_renderers
        self._renderer = pyrender.OffscreenRenderer(intrinsics.width, intrinsics.height)
        _live_renderers += 1
        self._asset_meshes: dict[str, list[tuple[pyrender.Mesh, int]]] = {}
        self._static = [pyrender.Mesh.from_trimesh(m) for m in table_and_floor(table)]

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

    def render(self, scene: Scene, camera_to_world: np.ndarray, amodal: bool = False) -> RenderedView:
        """Render the scene from one OpenCV camera-to-world (4, 4) pose.

        With ``amodal``, each object is also rendered alone (nodes left out of the segmentation
        map are not drawn), to count its unoccluded pixels for the visible fraction.
        """
        k = self.intrinsics
        pr_scene = pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[0, 0, 0])
        seg_map = {}
        object_nodes: dict[int, list] = {}
        for mesh in self._static:
            seg_map[pr_scene.add(mesh)] = (0, 0, 0)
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
        )
        if amodal:
            for inst, nodes in object_nodes.items():
                _, alone = self._renderer.render(
                    pr_scene, flags=pyrender.RenderFlags.SEG, seg_node_map={n: (inst, 0, 0) for n in nodes}
                )
                view.amodal_pixels[inst] = int(np.count_nonzero(alone))
        return view
