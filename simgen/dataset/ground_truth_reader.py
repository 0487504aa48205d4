"""Reader of the hidden ground truth. For evaluation code only: trainers must never use it.

Pose convention (DESIGN.md): ``p_cam = s * R @ p_nocs + t`` with R, t from the view, s the
instance's bounding-box diagonal in metres and ``size`` the NOCS-frame extents (norm 1).
"""

from __future__ import annotations

import dataclasses
import json
from functools import lru_cache
from pathlib import Path

import numpy as np
import trimesh

from simgen.dataset import layout
from simgen.dataset.npz import read_npz


@dataclasses.dataclass
class InstanceGroundTruth:
    """One instance in one view."""

    instance_id: int
    category: str
    asset_id: str
    rotation: np.ndarray  # (3, 3) NOCS -> camera
    translation: np.ndarray  # (3,) metres, camera frame
    scale: float  # s, metres
    size: np.ndarray  # (3,) NOCS extents
    symmetry: str  # 'y', 'y_unless_handle_visible' or 'none'
    handle_visible: bool
    visible_fraction: float
    visible_pixels: int
    observed: bool  # present in the observations of this view

    @property
    def nocs_to_camera(self) -> np.ndarray:
        """(4, 4) similarity transform: p_cam = T @ [p_nocs, 1]."""
        T = np.eye(4, dtype=np.float32)
        T[:3, :3] = self.scale * self.rotation
        T[:3, 3] = self.translation
        return T

    @property
    def symmetric_about_y(self) -> bool:
        return self.symmetry == "y" or (self.symmetry == "y_unless_handle_visible" and not self.handle_visible)


@dataclasses.dataclass
class AssetGroundTruth:
    asset_id: str
    category: str
    mesh: trimesh.Trimesh  # NOCS frame
    part_labels: np.ndarray
    dense_points: np.ndarray  # (M, 3) float32 canonical complete-shape points
    metric_scale: float
    size: np.ndarray
    params: dict
    source: str


class GroundTruthReader:
    """Read ``DIR/ground_truth``."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if not (self.root / layout.GROUND_TRUTH).is_dir():
            raise FileNotFoundError(f"{self.root}: no {layout.GROUND_TRUTH}/ folder")

    def scene_arrays(self, index: int) -> dict[str, np.ndarray]:
        return read_npz(layout.ground_truth_path(self.root, index))

    def view(self, index: int, view: int = 0) -> list[InstanceGroundTruth]:
        """All instances of a scene (observed or not) in one view, in instance-id order."""
        d = self.scene_arrays(index)
        p = f"view_{view}/"
        if p + "rotations" not in d:
            raise KeyError(f"scene {index} has no view {view}")
        return [
            InstanceGroundTruth(
                instance_id=int(d["instance_ids"][k]),
                category=str(d["categories"][k]),
                asset_id=str(d["asset_ids"][k]),
                rotation=d[p + "rotations"][k],
                translation=d[p + "translations"][k],
                scale=float(d["scales"][k]),
                size=d["sizes"][k],
                symmetry=str(d["symmetry"][k]),
                handle_visible=bool(d[p + "handle_visible"][k]),
                visible_fraction=float(d[p + "visible_fraction"][k]),
                visible_pixels=int(d[p + "visible_pixels"][k]),
                observed=bool(d[p + "observed"][k]),
            )
            for k in range(len(d["instance_ids"]))
        ]

    @lru_cache(maxsize=256)
    def asset(self, asset_id: str) -> AssetGroundTruth:
        d = read_npz(layout.gt_asset_path(self.root, asset_id))
        return AssetGroundTruth(
            asset_id=asset_id,
            category=str(d["category"]),
            mesh=trimesh.Trimesh(d["vertices"], d["faces"], process=False),
            part_labels=d["part_labels"],
            dense_points=d["dense_points"],
            metric_scale=float(d["metric_scale"]),
            size=d["size"],
            params=json.loads(str(d["params_json"])),
            source=str(d["source"]),
        )
