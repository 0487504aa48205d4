"""The estimator contract shared by the baselines, the trained network and the grasping env.

An estimator sees what a trainer may see — one scene's observations (``SceneObservation``:
per view the depth, calibration, observed masks and per-instance partial clouds) and the
category shape priors — and returns, per view and per observed instance, a pose/size estimate
and a canonical shape.

Pose convention (DESIGN.md): ``p_cam = scale * rotation @ p_nocs + translation``; ``scale`` is
the bounding-box diagonal in metres, ``size`` the NOCS-frame box extents (norm 1), so the
metric box is ``scale * size``.

Randomness: an estimate depends on the scene's observations, the priors and the estimator's
``seed`` only — never on which scenes were estimated before it. A randomised estimator draws
from generators derived per item with ``SeedSequence([seed, scene_index, view_index(,
instance_id)])`` (``selfsrpe.randomness``) and carries no generator from one scene to the next.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol, runtime_checkable

import numpy as np

from selfsrpe.randomness import item_rng
from simgen.dataset.observation_reader import SceneObservation, ViewObservation


@dataclasses.dataclass
class InstanceEstimate:
    """One estimated instance in one view (camera frame: OpenCV, metres).

    Attributes:
        instance_id: the id of the observed instance (``ViewObservation.instance_ids``).
        category: its category (as observed).
        rotation: (3, 3) float NOCS -> camera rotation.
        translation: (3,) float metres, camera frame.
        scale: bounding-box diagonal, metres.
        size: (3,) NOCS-frame box extents (norm 1).
        shape: (M, 3) float32 reconstructed complete shape in the NOCS frame.
        score: confidence in [0, 1]; higher is more confident (used to rank for AP).
        posed_shape: (P, 3) float32 NOCS-frame shape the pose and size were fitted to, when that is
            not ``shape`` (the network with ``pose_shape: prior`` poses the category prior); None
            when it is ``shape``. A consumer that acts on the pose (a grasp planner) wants this one.
    """

    instance_id: int
    category: str
    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    size: np.ndarray
    shape: np.ndarray
    score: float = 1.0
    posed_shape: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.rotation = np.asarray(self.rotation, dtype=np.float64).reshape(3, 3)
        self.translation = np.asarray(self.translation, dtype=np.float64).reshape(3)
        self.size = np.asarray(self.size, dtype=np.float64).reshape(3)
        self.shape = np.asarray(self.shape, dtype=np.float32).reshape(-1, 3)
        if self.posed_shape is not None:
            self.posed_shape = np.asarray(self.posed_shape, dtype=np.float32).reshape(-1, 3)
        self.scale = float(self.scale)
        self.score = float(self.score)

    @property
    def box_shape(self) -> np.ndarray:
        """(P, 3) the NOCS-frame shape the pose and box were fitted to: ``posed_shape`` when set,
        else ``shape``."""
        return self.shape if self.posed_shape is None else self.posed_shape

    @property
    def nocs_to_camera(self) -> np.ndarray:
        """(4, 4) similarity transform p_cam = T @ [p_nocs, 1]."""
        T = np.eye(4)
        T[:3, :3] = self.scale * self.rotation
        T[:3, 3] = self.translation
        return T


@runtime_checkable
class Estimator(Protocol):
    """Anything that turns a scene's observations and the priors into instance estimates."""

    name: str

    # Optional: ``seed`` (int) and ``configuration() -> dict``, recorded in the evaluation report.

    def estimate(self, scene: SceneObservation, priors: dict[str, np.ndarray]) -> list[list[InstanceEstimate]]:
        """One list of estimates per view of ``scene``, one estimate per observed instance."""
        ...


class PerViewEstimator:
    """Base for estimators that treat each view (and each instance) independently.

    ``estimate_view`` hands every instance its own numpy Generator, from
    ``item_rng(seed, scene_index, view_index, instance_id)``; deterministic estimators ignore it.
    """

    name = "per-view"
    seed = 0

    def estimate(self, scene: SceneObservation, priors: dict[str, np.ndarray]) -> list[list[InstanceEstimate]]:
        return [self.estimate_view(view, priors, scene.index, v) for v, view in enumerate(scene.views)]

    def estimate_view(self, view: ViewObservation, priors: dict[str, np.ndarray], scene_index: int,
                      view_index: int) -> list[InstanceEstimate]:
        return [
            self.estimate_instance(view.points[k], view.normals[k], str(view.categories[k]), int(view.instance_ids[k]),
                                   priors, rng=self.instance_rng(scene_index, view_index, int(view.instance_ids[k])))
            for k in range(len(view.instance_ids))
        ]

    def instance_rng(self, scene_index: int, view_index: int, instance_id: int) -> np.random.Generator:
        """The Generator of one instance of one view: ``SeedSequence([seed, scene, view, instance])``."""
        return item_rng(self.seed, scene_index, view_index, instance_id)

    def estimate_instance(self, points: np.ndarray, normals: np.ndarray, category: str, instance_id: int,
                          priors: dict[str, np.ndarray], *, rng: np.random.Generator) -> InstanceEstimate:
        """One instance: (N0, 3) camera-frame points and normals; ``rng`` is its own Generator."""
        raise NotImplementedError

    def configuration(self) -> dict:
        """Plain data that, with ``seed`` and the data, defines the output (``metrics.json`` records it)."""
        return {}
