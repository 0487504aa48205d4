"""Ground truth of a NOCS-layout dataset, for evaluation only (``GroundTruthReader``'s interface).

Read as the NOCS evaluation reads it (hughw19/NOCS_CVPR2019 ``utils.py`` ``compute_mAP``; the
``gts.zip`` pickles that SPD / object-deformnet evaluate against)::

    gts/<split>/results_<split>_<scene folder>_<frame:04d>.pkl
        gt_class_ids          (K,) NOCS class ids (1 bottle ... 6 mug)
        gt_RTs                (K, 4, 4) [s * R | t], t in metres, camera frame: p_cam = sR p_nocs + t
        gt_scales             (K, 3) NOCS-frame extents of the model (norm ~1); metric box = s * extents
        gt_handle_visibility  (K,) 1 = the mug's handle is seen (0 only for mugs)

searched for in ``gts/`` beside the split folder, in its parent and in the export root. A pickle
holds no instance ids: its entries are in the order NOCS's ``process_data`` builds them, the
``_meta.txt`` instances of non-zero class in increasing id that appear in the mask (or, when the
counts say so, all of them); an ``gt_instance_ids`` array, when present, names them explicitly.
Models (for the dense canonical points): ``obj_models/<split>/<name>.obj`` (real, in metres) or
``obj_models/<split>/<synset>/<model_id>/model.obj`` (CAMERA, z flipped as NOCS's ``load_mesh``),
brought into the NOCS frame by ``import_common_truth.nocs_asset``.

NOCS records no visible fraction (NaN here) and no clean mask: ``visible_pixels`` counts the
instance's pixels in ``_mask.png`` (the detector's mask the observations use).

The pickles are decoded with an unpickler that accepts numpy arrays and plain Python values only.
"""

from __future__ import annotations

import io
import pickle
import re
import warnings
from functools import lru_cache
from pathlib import Path

import numpy as np

from simgen.dataset.ground_truth_reader import AssetGroundTruth, InstanceGroundTruth
from simgen.dataset.import_common import ImportedDatasetWarning
from simgen.dataset.import_common_truth import DENSE_POINTS, load_mesh, nocs_asset, split_similarity
from simgen.dataset.import_nocs import NOCS_CLASSES, NocsObservationReader, read_nocs_mask
from simgen.pipeline import symmetry_label

_PICKLE_NAME = re.compile(r"_(scene_\d+|\d{5})_(\d{4})\.pkl$")
_ALLOWED = {
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"), ("numpy", "dtype"), ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"), ("builtins", "slice"), ("collections", "OrderedDict"),
    ("_codecs", "encode"), ("copy_reg", "_reconstructor"), ("copyreg", "_reconstructor"), ("__builtin__", "object"), ("builtins", "object"),
}


class _ArraysOnly(pickle.Unpickler):
    def find_class(self, module, name):
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name} (only numpy arrays and plain values)")


def read_gt_pickle(path: Path) -> dict:
    """A NOCS ground-truth pickle (Python 2 cPickle or Python 3) as a dict, numpy arrays only."""
    try:
        data = _ArraysOnly(io.BytesIO(Path(path).read_bytes()), encoding="latin1").load()
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: missing") from None
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError) as exc:
        raise ValueError(f"{path}: not a NOCS ground-truth pickle ({type(exc).__name__}: {exc})") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a dict, got {type(data).__name__}")
    missing = [k for k in ("gt_class_ids", "gt_RTs", "gt_scales") if k not in data]
    if missing:
        raise ValueError(f"{path}: no {', '.join(missing)} (keys: {', '.join(map(str, data))})")
    return data


def _search_bases(obs: NocsObservationReader) -> list[Path]:
    bases = [obs.split, obs.split.parent, obs.split.parent.parent, obs.root]
    if obs.sidecar is not None:
        bases.insert(0, obs.sidecar.path.parent)
    out = []
    for b in bases:
        b = b.resolve()
        if b not in out:
            out.append(b)
    return out


def _prefer_split(paths: list[Path], split: Path, what: str, key: str) -> Path:
    """One of several candidate files: the one whose path names the split folder."""
    if len(paths) == 1:
        return paths[0]
    names = {split.name, f"real_{split.name}"}
    named = [p for p in paths if names & set(p.parts)]
    if len(named) == 1:
        return named[0]
    raise ValueError(f"{what} {key}: several candidates ({', '.join(map(str, paths[:4]))}); keep one split's")


class NocsGroundTruthReader:
    """``GroundTruthReader``'s interface over a NOCS-layout dataset (evaluation only).

    Args:
        root: the dataset folder (as given to ``NocsObservationReader``).
        observations: that reader (made here when not given); its frame -> (scene, view) mapping
            and its ``min_visible_pixels`` decide which instances count as observed.
        dense_points: points of each model's complete canonical shape (``gt_dense_points``).
    """

    def __init__(self, root: str | Path, observations: NocsObservationReader | None = None, seed: int | None = None,
                 dense_points: int = DENSE_POINTS):
        self.observations = observations if observations is not None else NocsObservationReader(root, seed=seed)
        self.root = Path(root)
        self.dense_points = dense_points
        self._pickles: dict[str, list[Path]] = {}
        self._model_dirs = []
        for base in _search_bases(self.observations):
            if (base / "gts").is_dir():
                for path in (base / "gts").rglob("results_*.pkl"):
                    m = _PICKLE_NAME.search(path.name)
                    if m:
                        key = f"{m.group(1)}/{m.group(2)}"
                        if path not in self._pickles.setdefault(key, []):
                            self._pickles[key].append(path)
            if (base / "obj_models").is_dir() and base / "obj_models" not in self._model_dirs:
                self._model_dirs.append(base / "obj_models")
        if not self._pickles:
            raise FileNotFoundError(
                f"{self.root}: no ground-truth pickles (gts/<split>/results_*_<scene>_<frame>.pkl) beside "
                f"{self.observations.split}, above it or in the export root")
        self._asset_categories: dict[str, str] = {}  # asset id -> category, as the views name them

    def pickle_path(self, key: str) -> Path:
        if key not in self._pickles:
            raise KeyError(f"{self.root}: no ground-truth pickle for frame {key}")
        return _prefer_split(self._pickles[key], self.observations.split, "ground-truth pickle of frame", key)

    def view(self, index: int, view: int = 0) -> list[InstanceGroundTruth]:
        """The pickle's instances of one frame, in instance-id order (observed or not)."""
        obs = self.observations
        frames = obs.frames_of(index)
        if not 0 <= view < len(frames):
            raise KeyError(f"scene {index} has no view {view}")
        ref = frames[view]
        path = self.pickle_path(ref.key)
        gt = read_gt_pickle(path)
        class_ids = np.asarray(gt["gt_class_ids"]).astype(int).reshape(-1)
        RTs = np.asarray(gt["gt_RTs"], dtype=np.float64).reshape(-1, 4, 4)
        scales = np.asarray(gt["gt_scales"], dtype=np.float64).reshape(-1, 3)
        handles = np.asarray(gt.get("gt_handle_visibility", np.ones(len(class_ids)))).reshape(-1)
        if not len(class_ids) == len(RTs) == len(scales) == len(handles):
            raise ValueError(f"{path}: gt_class_ids, gt_RTs, gt_scales, gt_handle_visibility differ in length "
                             f"({len(class_ids)}, {len(RTs)}, {len(scales)}, {len(handles)})")
        meta = {m.instance_id: m for m in obs.meta(ref) if m.class_id > 0}
        mask = read_nocs_mask(obs.split / f"{ref.key}_mask.png")
        ids, counts = np.unique(mask[mask > 0], return_counts=True)
        pixels = {int(i): int(c) for i, c in zip(ids, counts)}
        instance_ids = self._instance_ids(gt, class_ids, meta, pixels, path)
        observed = obs.observed_ids(index, view)
        out = []
        for k, iid in enumerate(instance_ids):
            category = NOCS_CLASSES[class_ids[k]]
            R, s = split_similarity(RTs[k, :3, :3], f"{path}: gt_RTs[{k}]")
            norm = float(np.linalg.norm(scales[k]))
            if not 0.5 < norm < 2.0:
                warnings.warn(ImportedDatasetWarning(
                    f"{path}: gt_scales[{k}] has norm {norm:.3g}; NOCS gives the normalised model's extents (norm ~1)"),
                    stacklevel=2)
            asset_id = meta[iid].model
            self._asset_categories[asset_id] = category
            out.append(InstanceGroundTruth(
                instance_id=int(iid), category=category, asset_id=asset_id, rotation=R,
                translation=RTs[k, :3, 3].astype(np.float32), scale=float(s), size=scales[k].astype(np.float32),
                symmetry=symmetry_label(category), handle_visible=bool(category == "mug" and handles[k] != 0),
                visible_fraction=float("nan"), visible_pixels=pixels.get(int(iid), 0),
                observed=int(iid) in observed,
            ))
        return sorted(out, key=lambda g: g.instance_id)

    @staticmethod
    def _instance_ids(gt: dict, class_ids: np.ndarray, meta: dict, pixels: dict, path: Path) -> list[int]:
        """The instance id of each pickle entry (see the module docstring)."""
        for key in ("gt_instance_ids", "instance_ids"):
            if key in gt:
                ids = [int(i) for i in np.asarray(gt[key]).reshape(-1)]
                if len(ids) != len(class_ids):
                    raise ValueError(f"{path}: {key} has {len(ids)} entries, gt_class_ids {len(class_ids)}")
                unknown = [i for i in ids if i not in meta]
                if unknown:
                    raise ValueError(f"{path}: {key} {unknown} are not instances of non-zero class in the _meta.txt")
                return ids
        in_mask = [i for i in sorted(meta) if pixels.get(i, 0) > 0]
        for candidate in (in_mask, sorted(meta)):
            if len(candidate) == len(class_ids) and all(meta[i].class_id == c for i, c in zip(candidate, class_ids)):
                return candidate
        raise ValueError(
            f"{path}: its {len(class_ids)} entries (classes {class_ids.tolist()}) match neither the {len(in_mask)} "
            f"meta instances present in the mask nor all {len(meta)} of non-zero class "
            f"(classes {[meta[i].class_id for i in in_mask]})")

    def model_path(self, asset_id: str) -> Path:
        """The ``.obj`` of a meta model name (real) or ``synset/model_id`` (CAMERA)."""
        words = asset_id.split("/")
        if not self._model_dirs:
            raise FileNotFoundError(f"{self.root}: no obj_models/ folder beside {self.observations.split} or above it")
        if len(words) == 2:
            candidates = [p for d in self._model_dirs for p in d.rglob("model.obj")
                          if p.parent.name == words[1] and p.parent.parent.name == words[0]]
        else:
            stem = words[0][:-4] + "_norm" if words[0].endswith(".npz") else words[0]
            candidates = [p for d in self._model_dirs for p in d.rglob(f"{stem}.obj")]
        if not candidates:
            raise FileNotFoundError(f"{self.root}: no model {asset_id!r} in {', '.join(map(str, self._model_dirs))}")
        return _prefer_split(sorted(candidates), self.observations.split, "model", asset_id)

    @lru_cache(maxsize=256)
    def asset(self, asset_id: str) -> AssetGroundTruth:
        path = self.model_path(asset_id)
        return nocs_asset(load_mesh(path), asset_id, self._asset_categories.get(asset_id, ""), str(path), self.dense_points,
                          flip_z=len(asset_id.split("/")) == 2)
