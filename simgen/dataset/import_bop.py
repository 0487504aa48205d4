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

Which object annotation k of an image shows: the sidecar frame's ``instance_obj_ids`` when it has
them (then ``scene_gt.json`` is never opened here). A BOP dataset records it only beside the pose,
in ``scene_gt.json``: without the sidecar list this reader reads the ``obj_id`` of each annotation
from it and nothing else (``read_annotation_objects`` drops every other key while parsing, so the
poses stay unread on this side). BOP objects have no category: it comes from the sidecar's ``obj_categories`` (obj_id ->
category; write one for a BOP dataset of your own), and the instance id of annotation k from the
sidecar frame's ``instance_ids`` (else k + 1). Extrinsics: ``cam_R_w2c``/``cam_t_w2c``, else the
sidecar's, else estimated from the table plane.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from simgen.dataset.import_common import (
    FrameRef,
    ImportedObservations,
    estimate_camera_to_world,
    find_sidecar,
    find_split as common_find_split,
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


def holds_scenes(folder: Path) -> bool:
    """Whether ``folder`` holds BOP scene folders (``NNNNNN/scene_camera.json``)."""
    return any(_SCENE_DIR.match(d.name) and (d / SCENE_CAMERA).is_file() for d in folder.iterdir() if d.is_dir())


def find_split(root: Path) -> Path:
    """The folder holding the scene folders: ``root`` or its one descendant that does (e.g. ``test``)."""
    return common_find_split(root, holds_scenes, "BOP", f"NNNNNN/{SCENE_CAMERA}")


def _default_scene_view(key: str) -> tuple[int, int]:
    scene, image = key.split("/")
    return int(scene), int(image)


def _sidecar_key(entry: dict) -> str:
    """The frame key "<scene:06d>/<im:06d>" of a sidecar entry: the scene folder from its ``path``
    (else ``scene_id`` / ``scene``), the image from ``im_id`` (else ``view``)."""
    path = entry.get("path")
    folder = next((p for p in reversed(Path(path).parts) if _SCENE_DIR.match(p)), None) if isinstance(path, str) else None
    scene = int(folder) if folder is not None else int(entry.get("scene_id", entry["scene"]))
    image = entry.get("im_id", entry.get("image_id", entry["view"]))
    return f"{scene:06d}/{int(image):06d}"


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
        self._instance_ids: dict[str, list[int]] = {}  # frame key -> instance id of each annotation
        self._frame_objects: dict[str, list[int]] = {}  # frame key -> obj_id of each annotation (sidecar)
        self._handles: dict[str, dict[int, bool]] = {}  # frame key -> instance id -> mug handle seen (sidecar)
        self._obj_categories: dict[int, str] = {}
        if sidecar is not None:
            entries = sidecar.raw.get("frames", [])
            if isinstance(entries, dict):
                entries = [{"frame": k, **v} for k, v in entries.items()]
            for entry in entries:
                key = _sidecar_key(entry)
                if entry.get("instance_ids") is not None:
                    self._instance_ids[key] = [int(i) for i in entry["instance_ids"]]
                if entry.get("handle_visible") is not None and entry.get("instance_ids") is not None:
                    self._handles[key] = {int(i): bool(h) for i, h in zip(entry["instance_ids"], entry["handle_visible"])}
                if entry.get("instance_obj_ids") is not None:
                    self._frame_objects[key] = [int(o) for o in entry["instance_obj_ids"]]
            by_obj = sidecar.raw.get("obj_categories") or sidecar.raw.get("categories_by_obj_id") or {}
            self._obj_categories = {int(k): str(v) for k, v in by_obj.items()}
        self._annotation_objects: dict[str, dict[int, list[int]]] = {}
        categories = (sidecar and sidecar.categories) or tuple(sorted(set(self._obj_categories.values())))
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
        """(instance id, category) of each annotation (mask_visib index) of a frame: the object of
        each annotation from the sidecar frame's ``instance_obj_ids``, else from ``scene_gt.json``
        (its ``obj_id`` only); the object's category from the sidecar's ``obj_categories``; the
        instance id from the sidecar frame's ``instance_ids`` (else annotation index + 1)."""
        scene, im = ref.key.split("/")
        if not self._obj_categories:
            raise ValueError(
                f"{self.split / scene}: BOP gives its objects no category; add "
                f'{{"obj_categories": {{"1": "mug", ...}}}} to a simgen_export.json at {self.root}')
        if ref.key in self._frame_objects:
            objs = self._frame_objects[ref.key]
        else:
            if scene not in self._annotation_objects:
                self._annotation_objects[scene] = read_annotation_objects(self.split / scene / "scene_gt.json")
            objs = self._annotation_objects[scene].get(int(im), [])
        unknown = sorted({o for o in objs if o not in self._obj_categories})
        if unknown:
            raise ValueError(f"{self.split / scene}: obj_id {unknown} have no category in obj_categories "
                             f"of {self.sidecar.path if self.sidecar else 'the sidecar'}")
        ids = self._instance_ids.get(ref.key, [k + 1 for k in range(len(objs))])
        if len(ids) != len(objs):
            raise ValueError(f"{self.sidecar.path}: frame {ref.key} lists {len(ids)} instance_ids, "
                             f"scene_gt.json {len(objs)} annotations")
        return [(i, self._obj_categories[o]) for i, o in zip(ids, objs)]

    def sidecar_handles(self, ref: FrameRef) -> dict[int, bool]:
        """Instance id -> mug handle visible, from the sidecar frame's ``handle_visible`` list
        (aligned with its ``instance_ids``); empty when it has none."""
        return dict(self._handles.get(ref.key, {}))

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
