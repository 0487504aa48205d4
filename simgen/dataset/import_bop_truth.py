"""Ground truth of a BOP scenewise dataset, for evaluation only (``GroundTruthReader``'s interface).

Read per the BOP format (thodan/bop_toolkit ``docs/bop_datasets_format.md``, ``inout.py``)::

    <scene:06d>/scene_gt.json       per image: [{obj_id, cam_R_m2c (3x3 row-wise), cam_t_m2c (mm)}, ...]
                                    (annotation k <-> mask_visib/<im>_<k:06d>.png)
    <scene:06d>/scene_gt_info.json  optional: px_count_visib, visib_fract per annotation (else the
                                    visible mask's pixels and NaN)
    models/models_info.json         per obj_id: size_x/y/z, min_x/y/z (mm), diameter, symmetries
    models/obj_<obj_id:06d>.ply     the model, mm, origin at the centre of its 3D bounding box

A simgen export's models carry the NOCS axes (y up; the models_info symmetries are continuous
about y for bottle, bowl and can), so the model frame is the NOCS frame scaled by s (mm):
``p_cam = R (s p_nocs) + t`` with R = cam_R_m2c, t = cam_t_m2c / 1000 and s = the model's
bounding-box diagonal in metres; size = the extents divided by that diagonal. BOP has no mug handle
visibility: an annotation's ``handle_visible`` (not a BOP key) or the sidecar frame's
``handle_visible`` list (aligned with its ``instance_ids``) is read when present, else the mug
counts as handle visible, not symmetric (NOCS's default for a missing flag).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from simgen.dataset.ground_truth_reader import AssetGroundTruth, InstanceGroundTruth
from simgen.dataset.import_bop import BopObservationReader, load_json
from simgen.dataset.import_common_truth import DENSE_POINTS, load_mesh, nocs_asset
from simgen.pipeline import symmetry_label


class BopGroundTruthReader:
    """``GroundTruthReader``'s interface over a BOP scenewise dataset (evaluation only).

    Args:
        root: the dataset folder (as given to ``BopObservationReader``).
        observations: that reader (made here when not given): frame mapping, annotation labels and
            ``min_visible_pixels`` (which instances count as observed).
        dense_points: points of each model's complete canonical shape.
    """

    def __init__(self, root: str | Path, observations: BopObservationReader | None = None, seed: int | None = None,
                 dense_points: int = DENSE_POINTS):
        self.observations = observations if observations is not None else BopObservationReader(root, seed=seed)
        self.root = Path(root)
        self.dense_points = dense_points
        obs = self.observations
        bases = ([obs.sidecar.path.parent] if obs.sidecar is not None else []) + [obs.split, obs.split.parent, self.root]
        self.models_dir = next((b / "models" for b in bases if (b / "models" / "models_info.json").is_file()), None)
        if self.models_dir is None:
            raise FileNotFoundError(f"{self.root}: no models/models_info.json beside {obs.split} or above it")
        self.models_info = load_json(self.models_dir / "models_info.json")
        self._asset_categories: dict[str, str] = {}

    @lru_cache(maxsize=64)
    def _scene_gt(self, scene: str) -> tuple[dict, dict]:
        folder = self.observations.split / scene
        info_path = folder / "scene_gt_info.json"
        return load_json(folder / "scene_gt.json"), (load_json(info_path) if info_path.is_file() else {})

    def view(self, index: int, view: int = 0) -> list[InstanceGroundTruth]:
        """The annotated instances of one image, in instance-id order (observed or not)."""
        obs = self.observations
        frames = obs.frames_of(index)
        if not 0 <= view < len(frames):
            raise KeyError(f"scene {index} has no view {view}")
        ref = frames[view]
        scene, im = ref.key.split("/")
        scene_gt, scene_info = self._scene_gt(scene)
        annotations = scene_gt.get(int(im))
        where = obs.split / scene / "scene_gt.json"
        if annotations is None:
            raise KeyError(f"{where}: no image {int(im)}")
        labels = obs.labels(ref)
        if len(labels) != len(annotations):
            raise ValueError(f"{where}: image {int(im)} has {len(annotations)} annotations, the masks {len(labels)}")
        infos = scene_info.get(int(im), [{}] * len(annotations))
        handles = obs.sidecar_handles(ref)
        observed = obs.observed_ids(index, view)
        _, mask, _, _, _ = obs.load_frame(ref)
        out = []
        for k, (a, (iid, category)) in enumerate(zip(annotations, labels)):
            obj_id = int(a["obj_id"])
            info = self.models_info.get(obj_id)
            if info is None:
                raise KeyError(f"{self.models_dir / 'models_info.json'}: no obj_id {obj_id} (annotation {k} of image "
                               f"{int(im)} in {where})")
            extents = np.array([info["size_x"], info["size_y"], info["size_z"]], dtype=np.float64)
            diagonal_mm = float(np.linalg.norm(extents))
            R = np.asarray(a["cam_R_m2c"], dtype=np.float64).reshape(3, 3)
            t = np.asarray(a["cam_t_m2c"], dtype=np.float64).reshape(3) / 1000.0
            handle = a.get("handle_visible", handles.get(iid, True))
            asset_id = f"obj_{obj_id:06d}"
            self._asset_categories[asset_id] = category
            out.append(InstanceGroundTruth(
                instance_id=int(iid), category=category, asset_id=asset_id, rotation=R.astype(np.float32),
                translation=t.astype(np.float32), scale=diagonal_mm / 1000.0,
                size=(extents / diagonal_mm).astype(np.float32), symmetry=symmetry_label(category),
                handle_visible=bool(category == "mug" and handle),
                visible_fraction=float(infos[k].get("visib_fract", float("nan"))) if k < len(infos) else float("nan"),
                visible_pixels=int(infos[k]["px_count_visib"]) if k < len(infos) and "px_count_visib" in infos[k]
                else int(np.count_nonzero(mask == iid)), observed=int(iid) in observed,
            ))
        return sorted(out, key=lambda g: g.instance_id)

    @lru_cache(maxsize=256)
    def asset(self, asset_id: str) -> AssetGroundTruth:
        path = self.models_dir / f"{asset_id}.ply"
        return nocs_asset(load_mesh(path), asset_id, self._asset_categories.get(asset_id, ""), str(path),
                          self.dense_points, unit_m=0.001)
