"""Reader of what a trainer may see: observations, camera calibration and category priors.

It never opens ``ground_truth/`` and works with that tree deleted. Opening an incomplete dataset
(generation unfinished, scenes or priors missing) warns with ``IncompleteDatasetWarning``.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np

from simgen.dataset import layout
from simgen.dataset.manifest import read_manifest
from simgen.dataset.npz import read_npz


class IncompleteDatasetWarning(UserWarning):
    """An opened dataset lacks scenes or priors, or its generation did not finish."""


@dataclasses.dataclass
class ViewObservation:
    """One camera view of a scene. Camera frame: OpenCV; metres.

    Attributes:
        depth: (H, W) float32 z-depth, 0 = no return.
        intrinsics: (3, 3) float32 K.
        camera_to_world: (4, 4) float32 extrinsics (world: z up, table top at z = 0).
        instance_mask: (H, W) int32 observed instance ids (0 = background), as a detector gives.
        instance_ids: (K,) int32 ids of the observed instances.
        categories: (K,) category names.
        points: (K, N0, 3) float32 partial clouds in the camera frame.
        normals: (K, N0, 3) float32 unit normals facing the camera.
        visible_pixels: (K,) int32.
        bbox_2d: (K, 4) int32 mask bounding boxes (u_min, v_min, u_max, v_max).
        rgb: (H, W, 3) uint8 sRGB colour image on the depth's pixel grid, or None (colour off).
        point_rgb: (K, N0, 3) uint8 colour of each point's pixel, or None (colour off).
    """

    depth: np.ndarray
    intrinsics: np.ndarray
    camera_to_world: np.ndarray
    instance_mask: np.ndarray
    instance_ids: np.ndarray
    categories: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    visible_pixels: np.ndarray
    bbox_2d: np.ndarray
    rgb: np.ndarray | None = None
    point_rgb: np.ndarray | None = None


#: ViewObservation fields a dataset holds only when its recipe enables colour.
OPTIONAL_VIEW_KEYS = ("rgb", "point_rgb")


@dataclasses.dataclass
class SceneObservation:
    index: int
    views: list[ViewObservation]


class ObservationReader:
    """Read ``DIR/observations`` and ``DIR/priors`` of a dataset."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        self._indices = sorted(layout.scene_index(p.name) for p in (self.root / layout.OBSERVATIONS).glob("scene_*.npz"))
        missing = self.missing()
        if missing:
            warnings.warn(
                IncompleteDatasetWarning(f"{self.root}: incomplete dataset: {'; '.join(missing)} "
                                         f"(simgen verify {self.root} checks it in full)"),
                stacklevel=2,
            )

    def missing(self) -> list[str]:
        """What this dataset lacks, from the manifest and observations/priors alone (no ground truth):
        an unfinished status, observation files of scenes asked for, priors of its categories."""
        missing = []
        status = self.manifest.get("status")
        if status != "complete":
            missing.append(f"status {status!r} in {layout.MANIFEST} (generation did not finish)")
        num_scenes = int(self.manifest.get("num_scenes", 0))
        absent = sorted(set(range(num_scenes)) - set(self._indices))
        if absent:
            names = ", ".join(layout.scene_name(i) for i in absent[:5]) + (", ..." if len(absent) > 5 else "")
            missing.append(f"{len(absent)} of {num_scenes} observation files missing ({names})")
        no_prior = [c for c in self.categories if not layout.prior_path(self.root, c).is_file()]
        if no_prior:
            missing.append(f"no prior in {layout.PRIORS}/ for {', '.join(no_prior)}")
        return missing

    def __len__(self) -> int:
        return len(self._indices)

    @property
    def indices(self) -> list[int]:
        return list(self._indices)

    @property
    def categories(self) -> tuple[str, ...]:
        return tuple(self.manifest["recipe"]["objects"]["categories"])

    def scene(self, index: int) -> SceneObservation:
        path = layout.observation_path(self.root, index)
        if not path.exists():
            raise KeyError(f"{path}: no such scene in {self.root}")
        data = read_npz(path)
        views = []
        for v in range(int(data["num_views"])):
            p = f"view_{v}/"
            views.append(ViewObservation(**{f.name: data[p + f.name] for f in dataclasses.fields(ViewObservation)
                                            if f.name not in OPTIONAL_VIEW_KEYS or p + f.name in data}))
        return SceneObservation(index, views)

    def prior(self, category: str) -> np.ndarray:
        """(Nr, 3) float32 shape prior of a category in the NOCS frame."""
        path = layout.prior_path(self.root, category)
        if not path.exists():
            raise KeyError(f"{path}: no prior for category {category!r}")
        return np.load(path)

    def priors(self) -> dict[str, np.ndarray]:
        return {c: self.prior(c) for c in self.categories}
