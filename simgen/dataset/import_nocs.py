"""Observations of a dataset in the NOCS layout (REAL275, CAMERA25 as published, or ``simgen export
--format nocs``): depth, instance masks, per-instance categories and intrinsics. Never opens the
ground truth (the ``gts/`` pickles, the models): that is ``simgen.dataset.import_nocs_truth``.

Layout read (hughw19/NOCS_CVPR2019, ``dataset.py``)::

    ROOT[/SPLIT]/scene_<n>/<frame:04d>_depth.png   uint16 z-depth in mm (0 = no return); a 3-channel
                                                   file is decoded as dataset.py does:
                                                   BGR channel 1 * 256 + BGR channel 2
    ROOT[/SPLIT]/scene_<n>/<frame:04d>_mask.png    instance ids: channel 2 of the BGR image (the red
                                                   channel), 255 = background
    ROOT[/SPLIT]/scene_<n>/<frame:04d>_meta.txt    one line per instance: "inst_id class_id model"
                                                   (real) or "inst_id class_id synset model_id"
                                                   (CAMERA); class 0 = a distractor, not cut out
    ROOT[/SPLIT]/scene_<n>/<frame:04d>_color.png   optional: colour (observations' rgb when present)

CAMERA25's folders are named ``NNNNN`` instead of ``scene_<n>``; both are read. Class ids:
1 bottle, 2 bowl, 3 camera, 4 can, 5 laptop, 6 mug. Intrinsics: the sidecar's per frame, else
REAL275's (fx 591.0125, fy 590.16775, cx 322.525, cy 244.11084) or, for a CAMERA folder (meta
lines of four words), CAMERA25's (577.5, 577.5, 319.5, 239.5). Extrinsics: the sidecar's, else
estimated from the table plane (``import_common.estimate_camera_to_world``).
"""

from __future__ import annotations

import dataclasses
import re
import warnings
from pathlib import Path

import numpy as np

from simgen import CATEGORIES
from simgen.camera import REAL275_CX, REAL275_CY, REAL275_FX, REAL275_FY
from simgen.dataset.import_common import (
    FrameRef,
    ImportedDatasetWarning,
    ImportedObservations,
    estimate_camera_to_world,
    find_sidecar,
    find_split as common_find_split,
    frames_from_sidecar,
    frames_without_sidecar,
    nocs_default_categories,
    read_png,
    read_rgb,
    read_sidecar,
    trailing_int,
)

#: NOCS class ids (index = id; 0 is the background / distractor class).
NOCS_CLASSES = ("BG", *CATEGORIES)  # 1 bottle, 2 bowl, 3 camera, 4 can, 5 laptop, 6 mug
REAL275_K = np.array([[REAL275_FX, 0, REAL275_CX], [0, REAL275_FY, REAL275_CY], [0, 0, 1]], dtype=np.float32)
CAMERA25_K = np.array([[577.5, 0, 319.5], [0, 577.5, 239.5], [0, 0, 1]], dtype=np.float32)
BACKGROUND = 255
_SCENE_DIR = re.compile(r"^(scene_\d+|\d{5})$")
_FRAME = re.compile(r"^(\d{4})_depth\.png$")



@dataclasses.dataclass(frozen=True)
class MetaLine:
    """One line of a ``_meta.txt``."""

    instance_id: int
    class_id: int
    model: str  # the model's name (real) or "synset/model_id" (CAMERA)
    synthetic: bool  # four words: a CAMERA (ShapeNet) model


def read_meta(path: Path) -> list[MetaLine]:
    """The instances a ``_meta.txt`` lists; errors name the file and the line."""
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: missing (each NOCS frame needs its _meta.txt: the classes of its instances)") from None
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        words = line.split()
        if not words:
            continue
        if len(words) not in (3, 4):
            raise ValueError(f"{path}:{n}: expected 'inst_id class_id model' or 'inst_id class_id synset model_id', "
                             f"got {line!r}")
        try:
            inst, cls = int(words[0]), int(words[1])
        except ValueError:
            raise ValueError(f"{path}:{n}: instance and class ids must be integers, got {line!r}") from None
        if not 0 <= cls < len(NOCS_CLASSES):
            raise ValueError(f"{path}:{n}: class id {cls} outside 0..{len(NOCS_CLASSES) - 1} "
                             f"({', '.join(f'{i} {c}' for i, c in enumerate(NOCS_CLASSES))})")
        out.append(MetaLine(inst, cls, "/".join(words[2:]), len(words) == 4))
    return out


def read_nocs_depth(path: Path) -> np.ndarray:
    """(H, W) float32 z-depth in metres from a NOCS ``_depth.png`` (uint16 mm, or the 3-channel
    encoding that ``dataset.py`` decodes as BGR[1] * 256 + BGR[2], i.e. G * 256 + R)."""
    raw = read_png(path)
    if raw.ndim == 3:
        mm = raw[:, :, 1].astype(np.uint16) * 256 + raw[:, :, 0].astype(np.uint16)  # RGB order: G, R
    elif raw.ndim == 2 and raw.dtype == np.uint16:
        mm = raw
    else:
        raise ValueError(f"{path}: unsupported depth image ({raw.dtype}, shape {raw.shape}); expected uint16 mm")
    return (mm.astype(np.float32) / np.float32(1000.0)).astype(np.float32)


def read_nocs_mask(path: Path) -> np.ndarray:
    """(H, W) int32 instance ids from a ``_mask.png`` (channel 2 of the BGR image as ``dataset.py``
    reads it: the red channel; 255 = background -> 0)."""
    raw = read_png(path)
    ids = raw[:, :, 0] if raw.ndim == 3 else raw  # a greyscale file: every BGR channel is the grey
    ids = ids.astype(np.int32)
    ids[ids == BACKGROUND] = 0
    return ids


def holds_scenes(folder: Path) -> bool:
    """Whether ``folder`` holds NOCS scene folders (``scene_<n>`` or ``NNNNN`` with ``NNNN_depth.png``)."""
    return any(_SCENE_DIR.match(d.name) and any(d.glob("*_depth.png")) for d in folder.iterdir() if d.is_dir())


def find_split(root: Path) -> Path:
    """The folder holding the scene folders: ``root`` or its one descendant that does (two levels at
    most: REAL275's ``real_test``, ``Real/test``, simgen export's ``real/test``)."""
    return common_find_split(root, holds_scenes, "NOCS", "scene_<n>/NNNN_depth.png or NNNNN/NNNN_depth.png")


def list_frames(split: Path) -> list[str]:
    """Frame keys ``"<scene folder>/<frame:04d>"`` in (scene number, frame) order."""
    keys = []
    scenes = sorted((d for d in split.iterdir() if d.is_dir() and _SCENE_DIR.match(d.name)),
                    key=lambda d: trailing_int(d.name))
    for d in scenes:
        frames = sorted(int(m.group(1)) for m in (_FRAME.match(p.name) for p in d.iterdir()) if m)
        keys += [f"{d.name}/{f:04d}" for f in frames]
    return keys


def _default_scene_view(key: str) -> tuple[int, int]:
    folder, frame = key.split("/")
    return trailing_int(folder), int(frame)


def _sidecar_key(entry: dict) -> str:
    """The frame key of a sidecar entry: "scene_<n>/<frame:04d>" from a path/prefix or scene+view."""
    for k in ("path", "prefix", "frame", "file"):
        value = entry.get(k)
        if isinstance(value, str):
            parts = Path(value).parts
            folder = next((p for p in reversed(parts[:-1]) if _SCENE_DIR.match(p)), None)
            m = re.match(r"^(\d{4})", parts[-1])
            if folder and m:
                return f"{folder}/{m.group(1)}"
    return f"scene_{int(entry['scene'])}/{int(entry['view']):04d}"


class NocsObservationReader(ImportedObservations):
    """``ObservationReader``'s interface over a NOCS-layout folder (observations only).

    Args:
        root: the dataset folder (the split folder itself, or a folder holding exactly one split).
        seed: seed of the point draw when the folder has no ``simgen_export.json`` (default 0); an
            export's sidecar seed always wins, so that the import reproduces the native draw.
    """

    format = "nocs"

    def __init__(self, root: str | Path, seed: int | None = None):
        root = Path(root)
        self.split = find_split(root)
        keys = list_frames(self.split)
        sidecar_path = find_sidecar(self.split)
        sidecar = None if sidecar_path is None else read_sidecar(sidecar_path, _sidecar_key)
        frames = frames_without_sidecar(keys) if sidecar is None else frames_from_sidecar(keys, sidecar, _default_scene_view)
        class_ids = (sidecar.raw.get("class_ids") if sidecar is not None else None) or {}
        wrong = {c: i for c, i in class_ids.items() if not (0 < int(i) < len(NOCS_CLASSES) and NOCS_CLASSES[int(i)] == c)}
        if wrong:
            raise ValueError(f"{sidecar.path}: class_ids {wrong} differ from NOCS's "
                             f"({', '.join(f'{i} {c}' for i, c in enumerate(NOCS_CLASSES) if i)})")
        categories = (sidecar and sidecar.categories) or nocs_default_categories()
        self._extrinsics_warned = False
        super().__init__(root, frames, sidecar, seed, categories)
        self._default_K = REAL275_K
        if keys and sidecar is None and any(m.synthetic for m in read_meta(self.split / f"{keys[0]}_meta.txt")):
            self._default_K = CAMERA25_K

    def frame_files(self) -> list[Path]:
        return [self.split / f"{ref.key}_{kind}" for views in self._views.values() for ref in views.values()
                for kind in ("depth.png", "mask.png", "meta.txt")]

    def meta(self, ref: FrameRef) -> list[MetaLine]:
        return read_meta(self.split / f"{ref.key}_meta.txt")

    def intrinsics(self, ref: FrameRef) -> np.ndarray:
        info = self.sidecar.frames.get(ref.key) if self.sidecar is not None else None
        return info.intrinsics if info is not None and info.intrinsics is not None else self._default_K

    def load_frame(self, ref: FrameRef):
        prefix = self.split / ref.key
        depth = read_nocs_depth(Path(f"{prefix}_depth.png"))
        mask = read_nocs_mask(Path(f"{prefix}_mask.png"))
        if mask.shape != depth.shape:
            raise ValueError(f"{prefix}_mask.png: {mask.shape} pixels, the depth image has {depth.shape}")
        categories = {m.instance_id: NOCS_CLASSES[m.class_id] for m in self.meta(ref) if m.class_id > 0}
        rgb = read_rgb(Path(f"{prefix}_color.png"))
        if rgb is not None and rgb.shape[:2] != depth.shape:
            rgb = None
        return depth, mask, self.intrinsics(ref), categories, rgb

    def frame_camera_to_world(self, ref: FrameRef, depth, mask, K) -> np.ndarray:
        info = self.sidecar.frames.get(ref.key) if self.sidecar is not None else None
        if info is not None and info.camera_to_world is not None:
            return info.camera_to_world
        if not self._extrinsics_warned:
            self._extrinsics_warned = True
            warnings.warn(ImportedDatasetWarning(
                f"{self.root}: the NOCS layout has no extrinsics: camera_to_world estimated from the table plane "
                "(its up axis is what training and the upright terms read)"), stacklevel=3)
        return estimate_camera_to_world(depth, mask, K, _plane_rng(self.seed, ref.scene, ref.view))


def _plane_rng(seed: int, scene: int, view: int) -> np.random.Generator:
    """Its own stream: the plane fit never touches the point draw's."""
    return np.random.default_rng(np.random.SeedSequence([seed, scene, view, 0x91A2E]))
