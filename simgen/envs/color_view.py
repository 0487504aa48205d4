"""Colour pictures of a grasping scene and the hand, for ``render_mode="rgb_array"`` and videos.

A pyrender pass of its own (lit, one flat colour per category, the hand in orange) from any
OpenCV camera pose. It is for people to look at; the observation's depth and masks come from
``simgen.render.DepthRenderer``.
"""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np
import pyrender
import trimesh

from simgen.camera import Intrinsics
from simgen.recipe import TableConfig
from simgen.render import table_and_floor
from simgen.scene import Scene
from simgen.transforms import OPENCV_TO_OPENGL, make_transform

#: RGBA colour per category (the grasping scenes' palette).
CATEGORY_COLOURS = {
    "bottle": (0.20, 0.55, 0.85, 1.0),
    "bowl": (0.90, 0.75, 0.25, 1.0),
    "camera": (0.25, 0.25, 0.30, 1.0),
    "can": (0.80, 0.25, 0.25, 1.0),
    "laptop": (0.65, 0.65, 0.70, 1.0),
    "mug": (0.35, 0.70, 0.40, 1.0),
}
HAND_COLOUR = (0.95, 0.50, 0.10, 1.0)
TABLE_COLOUR = (0.72, 0.62, 0.50, 1.0)
FLOOR_COLOUR = (0.30, 0.30, 0.32, 1.0)


def _material(rgba) -> pyrender.MetallicRoughnessMaterial:
    return pyrender.MetallicRoughnessMaterial(baseColorFactor=rgba, metallicFactor=0.0, roughnessFactor=0.8)


class ColorRenderer:
    """Lit colour images (H, W, 3) uint8 of a scene plus boxes (the hand) from an OpenCV camera.

    It draws with an offscreen renderer it borrows (``DepthRenderer.offscreen``, of the same image
    size) and does not own: pyrender's EGL renderers cannot be deleted one of two.
    """

    def __init__(self, offscreen: pyrender.OffscreenRenderer, intrinsics: Intrinsics, table: TableConfig,
                 znear: float = 0.05, zfar: float = 5.0):
        if (offscreen.viewport_width, offscreen.viewport_height) != (intrinsics.width, intrinsics.height):
            raise ValueError(f"offscreen renderer is {offscreen.viewport_width}x{offscreen.viewport_height}, "
                             f"the camera {intrinsics.width}x{intrinsics.height}")
        self.intrinsics = intrinsics
        self.znear, self.zfar = znear, zfar
        self._renderer = offscreen
        self._asset_meshes: dict[str, pyrender.Mesh] = {}
        table_box, floor = table_and_floor(table)
        self._static = [pyrender.Mesh.from_trimesh(table_box, material=_material(TABLE_COLOUR)),
                        pyrender.Mesh.from_trimesh(floor, material=_material(FLOOR_COLOUR))]
        self._unit_box = trimesh.creation.box((2.0, 2.0, 2.0))  # half extents 1, scaled per box

    def close(self) -> None:
        self._renderer = None  # borrowed: its owner deletes it

    def _mesh(self, asset) -> pyrender.Mesh:
        mesh = self._asset_meshes.get(asset.asset_id)
        if mesh is None:
            metric = asset.mesh.copy()
            metric.apply_scale(asset.metric_scale)
            colour = CATEGORY_COLOURS.get(asset.category, (0.6, 0.6, 0.6, 1.0))
            mesh = self._asset_meshes[asset.asset_id] = pyrender.Mesh.from_trimesh(metric, material=_material(colour))
        return mesh

    def render(self, scene: Scene, camera_to_world: np.ndarray,
               boxes: list[tuple[np.ndarray, np.ndarray]] = ()) -> np.ndarray:
        """(H, W, 3) uint8 picture; ``boxes``: [(box -> world (4, 4), half extents (3,))] drawn in the hand's colour."""
        k = self.intrinsics
        pr_scene = pyrender.Scene(bg_color=[1.0, 1.0, 1.0, 1.0], ambient_light=[0.35, 0.35, 0.35])
        for mesh in self._static:
            pr_scene.add(mesh)
        for obj in scene.objects:
            pr_scene.add(self._mesh(obj.asset), pose=obj.nocs_to_world)
        hand = _material(HAND_COLOUR)
        for box_to_world, half in boxes:
            box = self._unit_box.copy()
            box.apply_scale(np.asarray(half, float))
            pr_scene.add(pyrender.Mesh.from_trimesh(box, material=hand), pose=box_to_world)
        camera = pyrender.IntrinsicsCamera(k.fx, k.fy, k.cx + 0.5, k.cy + 0.5, znear=self.znear, zfar=self.zfar)
        camera_pose = camera_to_world @ OPENCV_TO_OPENGL
        pr_scene.add(camera, pose=camera_pose)
        # A key light from above the camera and a fill from above the table.
        pr_scene.add(pyrender.DirectionalLight(color=np.ones(3), intensity=2.5), pose=camera_pose)
        pr_scene.add(pyrender.DirectionalLight(color=np.ones(3), intensity=1.5),
                     pose=make_transform(translation=[0.0, 0.0, 2.0]))
        colour, _ = self._renderer.render(pr_scene)
        return np.ascontiguousarray(colour[..., :3], dtype=np.uint8)
