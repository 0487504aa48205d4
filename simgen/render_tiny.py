"""PyBullet ``ER_TINY_RENDERER`` adapter with the same interface as ``DepthRenderer``.

It exists as the reference point of the generation benchmark (what a user gets from
PyBullet alone) and as an independent check of the pyrender path: both must agree on depth.
"""

from __future__ import annotations

import numpy as np
import pybullet
from pybullet_utils import bullet_client

from simgen.assets.base import Asset
from simgen.camera import Intrinsics
from simgen.recipe import TableConfig
from simgen.render import RenderedView
from simgen.stdio import silenced_stdout
from simgen.scene import Scene
from simgen.transforms import OPENCV_TO_OPENGL, invert, to_pos_quat


def opengl_projection(k: Intrinsics, znear: float, zfar: float) -> np.ndarray:
    """(4, 4) OpenGL projection of pinhole intrinsics (image row 0 at the top).

    The principal point moves by half a pixel: OpenGL samples pixel centres at +0.5, OpenCV at 0.
    """
    w, h = k.width, k.height
    cx, cy = k.cx + 0.5, k.cy + 0.5
    return np.array(
        [
            [2 * k.fx / w, 0, 1 - 2 * cx / w, 0],
            [0, 2 * k.fy / h, 2 * cy / h - 1, 0],
            [0, 0, -(zfar + znear) / (zfar - znear), -2 * zfar * znear / (zfar - znear)],
            [0, 0, -1, 0],
        ]
    )


class TinyDepthRenderer:
    """CPU rasteriser built into PyBullet; depth and instance ids (no part ids)."""

    def __init__(self, intrinsics: Intrinsics, table: TableConfig, znear: float = 0.05, zfar: float = 5.0):
        self.intrinsics = intrinsics
        self.znear, self.zfar = znear, zfar
        with silenced_stdout():  # pybullet prints 'argv[0]=' on connect
            self.client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        # The same static table and floor as DepthRenderer, so both draw the same picture.
        for half, z in (((table.size_x / 2, table.size_y / 2, table.thickness / 2), -table.thickness / 2),
                        ((10.0, 10.0, 0.01), -table.floor_depth - 0.01)):
            box = self.client.createVisualShape(pybullet.GEOM_BOX, halfExtents=list(half))
            self.client.createMultiBody(0, -1, box, basePosition=[0, 0, z])
        self._visuals: dict[str, int] = {}
        self._projection = opengl_projection(intrinsics, znear, zfar).T.flatten().tolist()

    def close(self) -> None:
        self.client.disconnect()

    def _visual(self, asset: Asset) -> int:
        if asset.asset_id not in self._visuals:
            v = np.asarray(asset.mesh.vertices) * asset.metric_scale
            self._visuals[asset.asset_id] = self.client.createVisualShape(
                pybullet.GEOM_MESH, vertices=v.tolist(), indices=np.asarray(asset.mesh.faces).ravel().tolist()
            )
        return self._visuals[asset.asset_id]

    def render(self, scene: Scene, camera_to_world: np.ndarray, amodal: bool = False) -> RenderedView:
        """Same contract as ``DepthRenderer.render``; part ids are all 0 (no handle labels)."""
        view = self._render_once(scene, camera_to_world)
        if amodal:
            for obj in scene.objects:
                alone = self._render_once(Scene(scene.scene_index, [obj]), camera_to_world)
                view.amodal_pixels[obj.instance_id] = int(np.count_nonzero(alone.instance_ids))
        return view

    def _render_once(self, scene: Scene, camera_to_world: np.ndarray) -> RenderedView:
        k = self.intrinsics
        bodies = {}
        for obj in scene.objects:
            pos, quat = to_pos_quat(obj.nocs_to_world)
            body = self.client.createMultiBody(0, -1, self._visual(obj.asset), basePosition=pos, baseOrientation=quat)
            bodies[body] = obj.instance_id
        try:
            view = invert(camera_to_world @ OPENCV_TO_OPENGL).T.flatten().tolist()
            _, _, _, zbuf, seg = self.client.getCameraImage(
                k.width, k.height, viewMatrix=view, projectionMatrix=self._projection,
                renderer=pybullet.ER_TINY_RENDERER,
            )
        finally:
            for body in bodies:
                self.client.removeBody(body)
        zbuf = np.asarray(zbuf, dtype=np.float64).reshape(k.height, k.width)
        seg = np.asarray(seg, dtype=np.int64).reshape(k.height, k.width)
        n, f = self.znear, self.zfar
        depth = (f * n / (f - (f - n) * zbuf)).astype(np.float32)
        depth[seg < 0] = 0.0  # nothing hit
        ids = np.zeros_like(seg, dtype=np.int32)
        for body, inst in bodies.items():
            ids[seg == body] = inst
        return RenderedView(depth=depth, instance_ids=ids, part_ids=np.zeros(seg.shape, np.uint8))
