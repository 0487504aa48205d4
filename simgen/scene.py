"""The engine-independent scene description that flows physics -> renderer -> observations.

PyBullet and pyrender never talk to each other: physics fills in settled poses of a ``Scene``,
the renderer reads them. Poses are of the *mesh* frame (the NOCS frame of the asset, scaled by
``metric_scale``), never of a centre-of-mass frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from simgen.assets.base import Asset


@dataclasses.dataclass
class SceneObject:
    """One object instance placed in a scene.

    Attributes:
        instance_id: 1-based id, unique within the scene (0 is background in id images).
        asset: the instance's model (NOCS-frame mesh and metric scale).
        nocs_to_world: (4, 4) rigid transform; a metric point is ``nocs_to_world @ (s * p_nocs)``
            with ``s = asset.metric_scale``, i.e. world = s * R p_nocs + t.
    """

    instance_id: int
    asset: Asset
    nocs_to_world: np.ndarray

    @property
    def category(self) -> str:
        return self.asset.category

    @property
    def scale(self) -> float:
        return self.asset.metric_scale

    def metric_vertices_world(self) -> np.ndarray:
        """(V, 3) float64 mesh vertices in the world frame, metres."""
        v = np.asarray(self.asset.mesh.vertices) * self.scale
        return v @ self.nocs_to_world[:3, :3].T + self.nocs_to_world[:3, 3]


@dataclasses.dataclass
class Scene:
    """Objects on a table whose top is the world plane z = 0, plus the cameras that look at it.

    Attributes:
        scene_index: position in the dataset.
        objects: the instances.
        camera_to_world: list of (4, 4) OpenCV camera-to-world transforms, one per view.
    """

    scene_index: int
    objects: list[SceneObject]
    camera_to_world: list[np.ndarray] = dataclasses.field(default_factory=list)
