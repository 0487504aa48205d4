"""What the NOCS and BOP importers share: the export sidecar, one view rebuilt from depth and a
mask, the table-plane extrinsics, the category priors and a reader with ``ObservationReader``'s
interface.

Observation side only: nothing here opens ground truth (pickles, ``scene_gt*.json``, models).

A view is rebuilt exactly as ``simgen.pipeline.SceneGenerator`` builds it: the per-instance clouds
come from ``simgen.observations.extract_instances`` fed with the points stream
``simgen.pipeline.view_rngs(seed, scene, view)[1]``, so an exported simgen dataset imports with the
same pixel draw as the native one (the points then differ only by the depth quantisation).

The sidecar ``simgen_export.json`` (written by ``simgen export`` at the export root) gives the
seed, ``points_per_instance``, ``min_visible_pixels``, the intrinsics (and extrinsics when known)
of each frame and the (scene, view) of each frame. Without it (a dataset as published) the
documented defaults apply: seed 0 (or the caller's), 1024 points, 150 pixels, each frame its own
scene (index = position in the sorted frame list, view 0) and the dataset's published intrinsics.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from PIL import Image

from simgen import CATEGORIES
from simgen.dataset import layout
from simgen.dataset.observation_reader import IncompleteDatasetWarning, SceneObservation, ViewObservation
from simgen.observations import extract_instances
from simgen.pipeline import view_rngs
from simgen.recipe import ObservationConfig

SIDECAR = "simgen_export.json"
#: Defaults of a dataset without sidecar (the recipe's defaults, ``simgen.recipe.ObservationConfig``).
DEFAULT_SEED = 0
DEFAULT_POINTS = ObservationConfig.points_per_instance
DEFAULT_MIN_VISIBLE_PIXELS = ObservationConfig.min_visible_pixels
DEFAULT_PRIOR_POINTS = ObservationConfig.prior_points


class ImportedDatasetWarning(UserWarning):
    """Something an imported dataset does not hold was filled in (priors, extrinsics)."""


# ---- the sidecar ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class FrameInfo:
    """What the sidecar says about one exported frame (image)."""

    scene: int
    view: int
    intrinsics: np.ndarray | None = None  # (3, 3) float32
    camera_to_world: np.ndarray | None = None  # (4, 4) float32, metres


@dataclasses.dataclass(frozen=True)
class Sidecar:
    """The parsed ``simgen_export.json``. ``frames``: frame key (see the importers) -> FrameInfo."""

    path: Path
    seed: int | None
    points_per_instance: int | None
    min_visible_pixels: int | None
    prior_points: int | None
    categories: tuple[str, ...] | None
    frames: dict[str, FrameInfo]
    raw: dict


def find_sidecar(folder: Path, levels: int = 2) -> Path | None:
    """``simgen_export.json`` in ``folder`` or up to ``levels`` folders above it, else None."""
    folder = Path(folder).resolve()
    for candidate in [folder, *folder.parents][: levels + 1]:
        if (candidate / SIDECAR).is_file():
            return candidate / SIDECAR
    return None


def _matrix(value, shape, where: str) -> np.ndarray:
    """A JSON matrix given as nested lists, a flat list, or (3 x 3 only) fx/fy/cx/cy."""
    if isinstance(value, dict) and shape == (3, 3):
        try:
            fx, fy, cx, cy = (float(value[k]) for k in ("fx", "fy", "cx", "cy"))
        except KeyError as exc:
            raise ValueError(f"{where}: intrinsics need fx, fy, cx, cy (missing {exc})") from None
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float32)
    arr = np.asarray(value, dtype=np.float64)
    if arr.size != int(np.prod(shape)):
        raise ValueError(f"{where}: expected a {shape[0]}x{shape[1]} matrix, got {arr.size} numbers")
    return arr.reshape(shape).astype(np.float32)


def _first(entry: dict, *keys):
    for k in keys:
        if k in entry and entry[k] is not None:
            return entry[k]
    return None


def read_sidecar(path: Path, frame_key: Callable[[dict], str]) -> Sidecar:
    """Parse a sidecar; ``frame_key(entry)`` names the frame of one entry of its frame list the way
    the importer names frames (so the two can be matched). Errors name the file and the key."""
    try:
        raw = json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: expected a JSON object")
    recipe_obs = (raw.get("recipe") or {}).get("observation", {}) if isinstance(raw.get("recipe"), dict) else {}

    def number(*keys):
        value = _first(raw, *keys)
        if value is None:
            value = _first(recipe_obs, *keys)
        return None if value is None else int(value)

    entries = raw.get("frames", [])
    if isinstance(entries, dict):  # {frame name: {...}}
        entries = [{"frame": k, **v} for k, v in entries.items()]
    frames = {}
    for n, entry in enumerate(entries):
        where = f"{path}: frames[{n}]"
        if not isinstance(entry, dict):
            raise ValueError(f"{where}: expected an object")
        scene, view = _first(entry, "scene", "scene_index"), _first(entry, "view", "view_index")
        if scene is None or view is None:
            raise ValueError(f"{where}: needs 'scene' and 'view'")
        K = _first(entry, "intrinsics", "K", "cam_K")
        c2w = _first(entry, "camera_to_world")
        frames[frame_key(entry)] = FrameInfo(int(scene), int(view),
                                             None if K is None else _matrix(K, (3, 3), f"{where}.intrinsics"),
                                             None if c2w is None else _matrix(c2w, (4, 4), f"{where}.camera_to_world"))
    categories = _first(raw, "categories", "priors")  # simgen export lists the recipe's categories' priors
    if categories is None and isinstance(raw.get("class_ids"), dict):
        categories = sorted(raw["class_ids"], key=lambda c: raw["class_ids"][c])
    if categories is None and isinstance(raw.get("recipe"), dict):
        categories = (raw["recipe"].get("objects") or {}).get("categories")
    return Sidecar(Path(path), None if _first(raw, "seed") is None else int(raw["seed"]),
                   number("points_per_instance"), number("min_visible_pixels"), number("prior_points"),
                   None if categories is None else tuple(str(c) for c in categories), frames, raw)


def find_split(root: Path, holds_scenes: Callable[[Path], bool], layout_name: str, looked_for: str) -> Path:
    """The folder holding a layout's scene folders: ``root``, or its one descendant (up to two
    levels down, e.g. NOCS ``real/test``, BOP ``test``) that does; errors name what was looked for."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such folder")
    if holds_scenes(root):
        return root
    level = [root]
    for _ in range(2):
        level = sorted(d for folder in level for d in folder.iterdir() if d.is_dir())
        splits = [d for d in level if holds_scenes(d)]
        if len(splits) == 1:
            return splits[0]
        if splits:
            raise ValueError(f"{root}: holds several {layout_name} splits "
                             f"({', '.join(str(d.relative_to(root)) for d in splits)}); give one of them")
    raise FileNotFoundError(f"{root}: no {layout_name} scene folders ({looked_for}) in it or two levels below")


# ---- images --------------------------------------------------------------------------------


def read_png(path: Path) -> np.ndarray:
    """The pixels of a PNG (uint8 or uint16, (H, W) or (H, W, C) in RGB order); errors name the file."""
    try:
        with Image.open(path) as im:
            if im.mode == "P":
                im = im.convert("RGB")
            arr = np.array(im)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: missing") from None
    except OSError as exc:
        raise ValueError(f"{path}: unreadable image ({exc})") from exc
    if arr.dtype == np.int32:  # PIL's 'I' mode for 16-bit greyscale
        arr = arr.astype(np.uint16)
    return arr


def read_rgb(path: Path) -> np.ndarray | None:
    """(H, W, 3) uint8 sRGB of a colour image, or None when the file is absent."""
    if not Path(path).is_file():
        return None
    with Image.open(path) as im:
        return np.array(im.convert("RGB"), dtype=np.uint8)


# ---- one view ------------------------------------------------------------------------------


def mask_bbox(mask: np.ndarray) -> np.ndarray:
    rows, cols = np.nonzero(mask)
    return np.array([cols.min(), rows.min(), cols.max(), rows.max()], dtype=np.int32)


def build_view(depth: np.ndarray, instance_mask: np.ndarray, K: np.ndarray, camera_to_world: np.ndarray,
               categories: dict[int, str], seed: int, scene: int, view: int, points_per_instance: int,
               min_visible_pixels: int, rgb: np.ndarray | None = None) -> ViewObservation:
    """A ``ViewObservation`` from an imported frame, cut out as ``SceneGenerator`` cuts it.

    Args:
        depth: (H, W) float32 z-depth, metres, 0 = no return.
        instance_mask: (H, W) int32 instance ids, 0 = background.
        K: (3, 3) intrinsics; camera_to_world: (4, 4) (NaN where unknown).
        categories: instance id -> category of the instances to cut out (others stay in the mask
            as occluders only).
        seed, scene, view: select the points stream ``view_rngs(seed, scene, view)[1]``.
        rgb: (H, W, 3) uint8 sRGB colour image on the depth grid, or None; when given, ``rgb`` and
            ``point_rgb`` (each point's pixel colour, as the pipeline takes it) are filled in.
    """
    K = np.asarray(K, dtype=np.float32)
    instances = extract_instances(depth, instance_mask, K, categories, points_per_instance, min_visible_pixels,
                                  view_rngs(seed, scene, view)[1], rgb=rgb)
    n0 = points_per_instance
    fields = dict(
        depth=depth.astype(np.float32),
        intrinsics=K,
        camera_to_world=np.asarray(camera_to_world, dtype=np.float32),
        instance_mask=instance_mask.astype(np.int32),
        instance_ids=np.array([i.instance_id for i in instances], dtype=np.int32),
        categories=np.array([i.category for i in instances], dtype="<U16"),
        points=np.stack([i.points for i in instances]) if instances else np.zeros((0, n0, 3), np.float32),
        normals=np.stack([i.normals for i in instances]) if instances else np.zeros((0, n0, 3), np.float32),
        visible_pixels=np.array([i.visible_pixels for i in instances], dtype=np.int32),
        bbox_2d=np.array([i.bbox_2d for i in instances], dtype=np.int32).reshape(-1, 4),
    )
    if rgb is not None:
        fields["rgb"] = rgb
        fields["point_rgb"] = (np.stack([i.colours for i in instances]) if instances
                               else np.zeros((0, n0, 3), np.uint8))
    return ViewObservation(**fields)


def valid_pixel_counts(depth: np.ndarray, instance_mask: np.ndarray) -> dict[int, int]:
    """Instance id -> pixels with a depth return (what ``min_visible_pixels`` is compared with)."""
    ids, counts = np.unique(instance_mask[(depth > 0) & (instance_mask > 0)], return_counts=True)
    return {int(i): int(c) for i, c in zip(ids, counts)}


# ---- extrinsics from the table plane -------------------------------------------------------


def estimate_camera_to_world(depth: np.ndarray, instance_mask: np.ndarray, K: np.ndarray,
                             rng: np.random.Generator, iterations: int = 200, inlier_m: float = 0.01,
                             samples: int = 20000) -> np.ndarray:
    """(4, 4) float32 camera -> world extrinsics from the dominant plane of the background pixels
    (RANSAC), for datasets that give none (NOCS): world z = the plane normal turned toward the
    camera (up), origin = where the optical axis meets the plane (the foot of the perpendicular
    when it does not), x = the camera's x projected on the plane. Only the up axis is meaningful
    (what the trainer and the upright terms read). All NaN when no plane is found.
    """
    from simgen.camera import point_map

    pts = point_map(depth, K)[(depth > 0) & (instance_mask == 0)].astype(np.float64)
    nan = np.full((4, 4), np.nan, np.float32)
    if len(pts) < 100:
        return nan
    if len(pts) > samples:
        pts = pts[rng.choice(len(pts), samples, replace=False)]
    best, best_count = None, 0
    for _ in range(iterations):
        a, b, c = pts[rng.choice(len(pts), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            continue
        n /= norm
        count = int(np.count_nonzero(np.abs((pts - a) @ n) < inlier_m))
        if count > best_count:
            best, best_count = (n, a), count
    if best is None or best_count < 0.2 * len(pts):
        return nan
    n, a = best
    inliers = pts[np.abs((pts - a) @ n) < inlier_m]  # least-squares refit on the inliers
    centre = inliers.mean(0)
    n = np.linalg.svd(inliers - centre, full_matrices=False)[2][-1]
    if n @ (0.0 - centre) < 0:  # the camera (origin) is above the table
        n = -n
    axis = np.array([0.0, 0.0, 1.0])
    denom = n @ axis
    origin = axis * ((n @ centre) / denom) if abs(denom) > 1e-6 else centre - n * (n @ centre)
    x = np.array([1.0, 0.0, 0.0]) - n * n[0]
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0.0, 1.0, 0.0]) - n * n[1]
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    world_to_cam = np.eye(4)
    world_to_cam[:3, :3] = np.stack([x, y, n], axis=1)  # columns: world axes in the camera frame
    world_to_cam[:3, 3] = origin
    return np.linalg.inv(world_to_cam).astype(np.float32)


# ---- priors --------------------------------------------------------------------------------


class Priors(Mapping):
    """Category -> (Nr, 3) float32 NOCS-frame prior, each made on first use (a procedural prior
    takes seconds) and kept: ``priors/<category>.npy`` of the export when it has one, else simgen's
    procedural category prior (``simgen.assets.library.category_prior``, seed 0, as ``simgen
    generate`` writes it). Warns, once per source, which it used."""

    def __init__(self, root: Path, categories: Sequence[str], prior_points: int):
        self.root, self.folder = Path(root), Path(root) / layout.PRIORS
        self._categories = tuple(categories)
        self.prior_points = prior_points
        self._made: dict[str, np.ndarray] = {}
        self._warned: set[str] = set()

    def __getitem__(self, category: str) -> np.ndarray:
        if category not in self._categories:
            raise KeyError(f"{self.root}: no prior for category {category!r}; have {', '.join(self._categories)}")
        if category not in self._made:
            path = self.folder / f"{category}.npy"
            if path.is_file():
                self._made[category] = np.load(path).astype(np.float32)
                self._warn("file", f"{self.root}: priors read from {self.folder}/")
            else:
                from simgen.assets.library import FAMILIES, category_prior

                if category not in FAMILIES:
                    raise KeyError(f"{self.root}: no prior for category {category!r} in {self.folder}/ and simgen "
                                   f"has no procedural family for it (families: {', '.join(sorted(FAMILIES))})")
                self._warn("procedural", f"{self.root}: no {layout.PRIORS}/ folder: using simgen's procedural "
                                         f"category priors ({self.prior_points} points, seed 0)")
                self._made[category] = category_prior(category, self.prior_points, seed=0)
        return self._made[category]

    def _warn(self, kind: str, message: str) -> None:
        if kind not in self._warned:
            self._warned.add(kind)
            warnings.warn(ImportedDatasetWarning(message), stacklevel=4)

    def __iter__(self):
        return iter(self._categories)

    def __len__(self) -> int:
        return len(self._categories)


# ---- the reader ----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class FrameRef:
    """One frame (image) of an imported dataset and the (scene, view) it becomes."""

    key: str  # the importer's name of the frame, e.g. "scene_1/0000" or "000001/000000"
    scene: int
    view: int


class ImportedObservations:
    """``ObservationReader``'s interface over frames of a foreign layout.

    Subclasses set ``format``, ``root`` and ``frames`` and implement ``load_frame(ref)`` ->
    (depth (H, W) float32 m, instance mask (H, W) int32, K (3, 3), categories {id: name},
    rgb or None) and ``frame_camera_to_world(ref, depth, mask, K)``.
    """

    format = "?"

    def __init__(self, root: Path, frames: list[FrameRef], sidecar: Sidecar | None, seed: int | None,
                 categories: Sequence[str]):
        self.root = Path(root)
        self.sidecar = sidecar
        if sidecar is not None and sidecar.seed is not None:
            if seed is not None and seed != sidecar.seed:
                warnings.warn(ImportedDatasetWarning(
                    f"{sidecar.path}: the export's seed {sidecar.seed} is used, not --seed {seed} "
                    "(the seed selects the point draw, and the export's reproduces the native dataset's)"),
                    stacklevel=3)
            seed = sidecar.seed
        self.seed = DEFAULT_SEED if seed is None else int(seed)
        self.points_per_instance = (sidecar and sidecar.points_per_instance) or DEFAULT_POINTS
        self.min_visible_pixels = (sidecar and sidecar.min_visible_pixels) or DEFAULT_MIN_VISIBLE_PIXELS
        self.prior_points = (sidecar and sidecar.prior_points) or DEFAULT_PRIOR_POINTS
        self._categories = tuple(categories)
        self._views: dict[int, dict[int, FrameRef]] = {}
        for ref in frames:
            if ref.view in self._views.setdefault(ref.scene, {}):
                raise ValueError(f"{self.root}: frames {self._views[ref.scene][ref.view].key} and {ref.key} "
                                 f"are both scene {ref.scene} view {ref.view}")
            self._views[ref.scene][ref.view] = ref
        for scene, views in self._views.items():
            if sorted(views) != list(range(len(views))):
                raise ValueError(f"{self.root}: scene {scene} has views {sorted(views)}; expected 0..{len(views) - 1}")
        self._priors: Priors | None = None
        self.manifest = {"format": self.format, "status": "complete", "num_scenes": len(self._views),
                         "recipe": {"objects": {"categories": list(self._categories)}},
                         "seed": self.seed, "sidecar": None if sidecar is None else str(sidecar.path)}
        if not self._views:
            warnings.warn(IncompleteDatasetWarning(f"{self.root}: no frames found ({self.format} layout)"), stacklevel=3)

    # the ObservationReader interface
    def __len__(self) -> int:
        return len(self._views)

    @property
    def indices(self) -> list[int]:
        return sorted(self._views)

    @property
    def categories(self) -> tuple[str, ...]:
        return self._categories

    def missing(self) -> list[str]:
        return [] if self._views else [f"no frames in the {self.format} layout"]

    def frames_of(self, index: int) -> list[FrameRef]:
        """The frames of scene ``index``, in view order."""
        if index not in self._views:
            raise KeyError(f"{self.root}: no scene {index} (have {len(self._views)} scenes)")
        views = self._views[index]
        return [views[v] for v in sorted(views)]

    def scene(self, index: int) -> SceneObservation:
        views = []
        for ref in self.frames_of(index):
            depth, mask, K, categories, rgb = self.load_frame(ref)
            c2w = self.frame_camera_to_world(ref, depth, mask, K)
            views.append(build_view(depth, mask, K, c2w, categories, self.seed, ref.scene, ref.view,
                                    self.points_per_instance, self.min_visible_pixels, rgb))
        return SceneObservation(index, views)

    def observed_ids(self, index: int, view: int) -> set[int]:
        """Ids of the instances the observations of (scene, view) hold (enough valid pixels), without
        cutting out clouds."""
        ref = self.frames_of(index)[view]
        depth, mask, _, categories, _ = self.load_frame(ref)
        counts = valid_pixel_counts(depth, mask)
        return {i for i in categories if counts.get(i, 0) >= self.min_visible_pixels}

    def prior(self, category: str) -> np.ndarray:
        """(Nr, 3) float32 shape prior of a category in the NOCS frame."""
        return self.priors()[category]

    def priors(self) -> Priors:
        """Category -> prior (a mapping that makes each prior when first asked for; see ``Priors``)."""
        if self._priors is None:
            roots = ([self.sidecar.path.parent] if self.sidecar is not None else []) + [self.root]
            root = next((r for r in roots if (r / layout.PRIORS).is_dir()), roots[0])
            self._priors = Priors(root, self._categories, self.prior_points)
        return self._priors

    def digest(self) -> str:
        """sha256 of the sidecar (when there is one) and the names and sizes of the frame files: what
        the report records as the dataset's identity (an import has no manifest)."""
        h = hashlib.sha256(self.format.encode())
        if self.sidecar is not None:
            h.update(self.sidecar.path.read_bytes())
        for path in sorted(self.frame_files()):
            h.update(f"{path.relative_to(self.root)}:{path.stat().st_size}\n".encode())
        return h.hexdigest()

    # for subclasses
    def frame_files(self) -> list[Path]:
        raise NotImplementedError

    def load_frame(self, ref: FrameRef):
        raise NotImplementedError

    def frame_camera_to_world(self, ref: FrameRef, depth, mask, K) -> np.ndarray:
        raise NotImplementedError


def frames_without_sidecar(keys: Sequence[str]) -> list[FrameRef]:
    """Each frame its own scene (view 0), numbered in the given (sorted) order."""
    return [FrameRef(k, n, 0) for n, k in enumerate(keys)]


def frames_from_sidecar(keys: Sequence[str], sidecar: Sidecar, default: Callable[[str], tuple[int, int]]) -> list[FrameRef]:
    """(scene, view) of each frame from the sidecar, or ``default(key)`` (the folder/frame
    numbers) for a frame it does not list."""
    out = []
    for k in keys:
        info = sidecar.frames.get(k)
        scene, view = (info.scene, info.view) if info is not None else default(k)
        out.append(FrameRef(k, scene, view))
    return out


def nocs_default_categories() -> tuple[str, ...]:
    return CATEGORIES


_INT = re.compile(r"(\d+)")


def trailing_int(name: str) -> int:
    """The last run of digits in a name: 'scene_12' -> 12, '000003' -> 3."""
    found = _INT.findall(name)
    if not found:
        raise ValueError(f"{name!r}: no number in the name")
    return int(found[-1])
