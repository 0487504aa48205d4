"""Observations of a dataset in the BOP scenewise layout (``simgen export --format bop``, or a BOP
dataset whose objects have NOCS categories): depth, visible masks, intrinsics and extrinsics.
The poses and models are ``simgen.dataset.import_bop_truth``'s.

Layout read (thodan/bop_toolkit ``docs/bop_datasets_format.md``, ``bop_toolkit_lib/inout.py``)::

    ROOT[/SPLIT]/<scene:06d>/scene_camera.json          per image id: cam_K (3x3 row-wise), depth_scale
                                                        (depth * depth_scale = mm), optional cam_R_w2c,
                                                        cam_t_w2c (mm)
    ROOT[/SPLIT]/<scene:06d>/depth/<im:06d>.png         uint16 depth
    ROOT[/SPLIT]/<scene:06d>/mask_visib/<im:06d>_<k:06d>.png
                                                        visible mask of annotation k of the image (> 0)
    ROOT[/SPLIT]/<scene:06d>/rgb/<im:06d>.png|.jpg      optional colour

Which object (and so which category) annotation k of an image is: BOP records it only beside the
pose, in ``scene_gt.json``. This reader takes it from the export's sidecar (``simgen_export.json``:
per frame the instance id and category of each annotation) and never opens ``scene_gt.json`` when
the sidecar has it. For a BOP dataset without a sidecar it reads the ``obj_id`` of each annotation
from ``scene_gt.json`` and nothing else (``read_annotation_objects`` drops every other key while
parsing), and takes the categories of the object ids from the sidecar's ``categories_by_obj_id``;
the poses stay unread on this side. Instance id = annotation index + 1 unless the sidecar says.
"""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import numpy as np

from simgen.dataset.import_common import (
    FrameRef,
    ImportedDatasetWarning,
    ImportedObservations,
    estimate_camera_to_world,
    find_sidecar,
    frames_from_sidecar,
    frames_without_sidecar,
    read_png,
    read_rgb,
    read_sidecar,
)

_SCENE_DIR = re.compile(r"^\d{6}$")
SCENE_CAMERA = "scene_camera.json"


def load_json(path: Path) -> dict:
    """A BOP JSON file with its integer keys turned into ints (as ``inout.load_json(keys_to_int=True)``)."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: missing") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from exc
    return {int(k) if isinstance(k, str) and k.lstrip("-").isdigit() else k: v for k, v in data.items()}


def read_scene_camera(path: Path) -> dict[int, dict]:
    """Image id -> {"K": (3, 3) float32, "depth_scale": float (mm per depth unit),
    "camera_to_world": (4, 4) float32 metres or None}."""
    out = {}
    for im_id, cam in load_json(path).items():
        where = f"{path}: image {im_id}"
        if "cam_K" not in cam:
            raise ValueError(f"{where}: no cam_K")
        K = np.asarray(cam["cam_K"], dtype=np.float64).reshape(3, 3).astype(np.float32)
        c2w = None
        if "cam_R_w2c" in cam and "cam_t_w2c" in cam:
            w2c = np.eye(4)
            w2c[:3, :3] = np.asarray(cam["cam_R_w2c"], dtype=np.float64).reshape(3, 3)
            w2c[:3, 3] = np.asarray(cam["cam_t_w2c"], dtype=np.float64).reshape(3) / 1000.0
            c2w = np.linalg.inv(w2c).astype(np.float32)
        out[int(im_id)] = {"K": K, "depth_scale": float(cam.get("depth_scale", 1.0)), "camera_to_world": c2w}
    return out


def read_annotation_objects(path: Path) -> dict[int, list[int]]:
    """Image id -> the ``obj_id`` of each annotation (in mask_visib order) of a ``scene_gt.json``.

    Only ``obj_id`` survives the parse (every other key, the poses, is dropped as each annotation
    is decoded): the association of a visible mask with an object, which BOP stores nowhere else.
    """
    def keep_obj_id(obj: dict):
        return {"obj_id": int(obj["obj_id"])} if "obj_id" in obj else obj

    try:
        data = json.loads(Path(path).read_text(), object_hook=keep_obj_id)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: missing (a BOP scene without sidecar names its masks' objects there)") from None
    return {int(k): [a["obj_id"] for a in v] for k, v in data.items()}


def find_split(root: Path) -> Path:
    """The folder holding the scene folders ``NNNNNN/scene_camera.json``: ``root`` or its one subfolder."""
    root = Path(root)

    def holds_scenes(folder: Path) -> bool:
        return any(_SCENE_DIR.match(d.name) and (d / SCENE_CAMERA).is_file() for d in folder.iterdir() if d.is_dir())

    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such folder")
    if holds_scenes(root):
        return root
    splits = sorted(d for d in root.iterdir() if d.is_dir() and holds_scenes(d))
    if len(splits) == 1:
        return splits[0]
    if not splits:
        raise FileNotFoundError(f"{root}: no BOP scene folders (NNNNNN/{SCENE_CAMERA}) in it or in its subfolders")
    raise ValueError(f"{root}: holds several BOP splits ({', '.join(d.name for d in splits)}); give one of them")


def _default_scene_view(key: str) -> tuple[int, int]:
    scene, image = key.split("/")
    return int(scene), int(image)


def _sidecar_key(entry: dict) -> str:
    """The frame key "<scene:06d>/<im:06d>" of a sidecar entry (explicit BOP ids, else scene/view)."""
    scene = entry.get("bop_scene", entry.get("scene_id", entry["scene"]))
    image = entry.get("bop_image", entry.get("im_id", entry.get("image_id", entry["view"])))
    return f"{int(scene):06d}/{int(image):06d}"


def _frame_labels(entry: dict) -> list[tuple[int, str]] | None:
    """(instance id, category) of each annotation of a sidecar frame entry, or None."""
    anns = entry.get("annotations", entry.get("instances"))
    if anns is None:
        return None
    return [(int(a["instance_id"]), str(a["category"])) for a in anns]


class BopObservationReader(ImportedObservations):
    """``ObservationReader``'s interface over a BOP scenewise folder (observations only).

    Args:
        root: the dataset folder (the split folder, or a folder holding exactly one split).
        seed: seed of the point draw when there is no sidecar (default 0); the sidecar's wins.
    """

    format = "bop"

    def __init__(self, root: str | Path, seed: int | None = None):
        root = Path(root)
        self.split = find_split(root)
        self._cameras: dict[str, dict[int, dict]] = {}
        keys = []
        for d in sorted(p for p in self.split.iterdir() if p.is_dir() and _SCENE_DIR.match(p.name)):
            if not (d / SCENE_CAMERA).is_file():
                continue
            self._cameras[d.name] = read_scene_camera(d / SCENE_CAMERA)
            keys += [f"{d.name}/{im:06d}" for im in sorted(self._cameras[d.name])
                     if (d / "depth" / f"{im:06d}.png").is_file()]
        sidecar_path = find_sidecar(self.split)
        sidecar = None if sidecar_path is None else read_sidecar(sidecar_path, _sidecar_key)
        frames = frames_without_sidecar(keys) if sidecar is None else frames_from_sidecar(keys, sidecar, _default_scene_view)
        self._labels: dict[str, list[tuple[int, str]]] = {}
        self._obj_categories: dict[int, str] = {}
        if sidecar is not None:
            entries = sidecar.raw.get("frames", [])
            if isinstance(entries, dict):
                entries = [{"frame": k, **v} for k, v in entries.items()]
            for entry in entries:
                labels = _frame_labels(entry)
                if labels is not None:
                    self._labels[_sidecar_key(entry)] = labels
            by_obj = sidecar.raw.get("categories_by_obj_id") or {}
            self._obj_categories = {int(k): str(v) for k, v in by_obj.items()}
        self._annotation_objects: dict[str, dict[int, list[int]]] = {}
        categories = (sidecar and sidecar.categories) or tuple(sorted(
            {c for labels in self._labels.values() for _, c in labels} | set(self._obj_categories.values())))
        super().__init__(root, frames, sidecar, seed, categories)

    def frame_files(self) -> list[Path]:
        files = []
        for views in self._views.values():
            for ref in views.values():
                scene, im = ref.key.split("/")
                files.append(self.split / scene / "depth" / f"{im}.png")
                files += sorted((self.split / scene / "mask_visib").glob(f"{im}_*.png"))
        return files

    def labels(self, ref: FrameRef) -> list[tuple[int, str]]:
        """(instance id, category) of each annotation (mask_visib index) of a frame."""
        if ref.key in self._labels:
            return self._labels[ref.key]
        scene, im = ref.key.split("/")
        if scene not in self._annotation_objects:
            if not self._obj_categories:
                raise ValueError(
                    f"{self.split / scene}: BOP gives its objects no category; add "
                    f'{{"categories_by_obj_id": {{"1": "mug", ...}}}} to a simgen_export.json at {self.root}')
            warnings.warn(ImportedDatasetWarning(
                f"{self.split / scene}: masks matched to objects through the obj_id of scene_gt.json (poses unread)"),
                stacklevel=3)
            self._annotation_objects[scene] = read_annotation_objects(self.split / scene / "scene_gt.json")
        objs = self._annotation_objects[scene].get(int(im), [])
        unknown = sorted({o for o in objs if o not in self._obj_categories})
        if unknown:
            raise ValueError(f"{self.split / scene}: obj_id {unknown} have no category in categories_by_obj_id")
        return [(k + 1, self._obj_categories[o]) for k, o in enumerate(objs)]

    def load_frame(self, ref: FrameRef):
        scene, im = ref.key.split("/")
        folder = self.split / scene
        cam = self._cameras[scene][int(im)]
        raw = read_png(folder / "depth" / f"{im}.png")
        if raw.ndim != 2:
            raise ValueError(f"{folder / 'depth' / im}.png: expected a single-channel uint16 depth image, got {raw.shape}")
        depth = (raw.astype(np.float64) * cam["depth_scale"] / 1000.0).astype(np.float32)
        mask = np.zeros(depth.shape, np.int32)
        categories = {}
        for k, (instance_id, category) in enumerate(self.labels(ref)):
            path = folder / "mask_visib" / f"{im}_{k:06d}.png"
            if not path.is_file():
                raise FileNotFoundError(f"{path}: missing (annotation {k} of image {im})")
            visib = read_png(path)
            visib = visib[..., 0] if visib.ndim == 3 else visib
            if visib.shape != depth.shape:
                raise ValueError(f"{path}: {visib.shape} pixels, the depth image has {depth.shape}")
            mask[visib > 0] = instance_id
            categories[instance_id] = category
        rgb = None
        for ext in ("png", "jpg"):
            rgb = read_rgb(folder / "rgb" / f"{im}.{ext}")
            if rgb is not None:
                break
        if rgb is not None and rgb.shape[:2] != depth.shape:
            rgb = None
        return depth, mask, cam["K"], categories, rgb

    def frame_camera_to_world(self, ref: FrameRef, depth, mask, K) -> np.ndarray:
        scene, im = ref.key.split("/")
        c2w = self._cameras[scene][int(im)]["camera_to_world"]
        if c2w is None:
            info = self.sidecar.frames.get(ref.key) if self.sidecar is not None else None
            c2w = info.camera_to_world if info is not None else None
        if c2w is None:
            c2w = estimate_camera_to_world(depth, mask, K, np.random.default_rng(
                np.random.SeedSequence([self.seed, ref.scene, ref.view, 0x91A2E])))
        return c2w
