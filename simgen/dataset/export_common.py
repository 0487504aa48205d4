"""What the NOCS and BOP exporters share: the source dataset, atomic file writes, and the
ground-truth renders that neither format can take from the observations.

Frames: the OpenCV camera of each view (x right, y down, z forward), metres. An instance's pose
is ``p_cam = s * R @ p_nocs + t`` (DESIGN.md). The renders here draw the ground-truth instance
meshes in those poses with pyrender (through ``simgen.render``'s offscreen renderer):

* ``coord``: the NOCS map of the visible surface, each pixel the NOCS coordinates of the surface
  seen there, as flat unlit vertex colours (no multisampling, so silhouettes are not blended);
* ``amodal``: each instance drawn alone (unoccluded), on a canvas cropped to its projected box
  (BOP counts truncated pixels too, up to three image sizes: ``-W..2W``, ``-H..2H``).

Exports are read from the native dataset with ``ObservationReader`` (depth, masks, colour: what
a trainer may see) and ``GroundTruthReader`` (poses, meshes: an export is evaluation data).
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import pickle
import shutil
from pathlib import Path
from typing import Iterator

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np
from PIL import Image

from simgen.config import load_dataclass
from simgen.dataset import layout
from simgen.dataset.ground_truth_reader import GroundTruthReader, InstanceGroundTruth
from simgen.dataset.observation_reader import ObservationReader, ViewObservation
from simgen.recipe import TableConfig

#: NOCS class ids (0 = background), the order of NOCS's ``synset_names``; BOP keeps them too.
NOCS_CLASS_IDS = {"bottle": 1, "bowl": 2, "camera": 3, "can": 4, "laptop": 5, "mug": 6}
#: Categories symmetric about the NOCS y axis whatever the view (mug only when its handle is hidden).
Y_SYMMETRIC = ("bottle", "bowl", "can")
SIDECAR = "simgen_export.json"
SIDECAR_VERSION = 1


class ExportError(ValueError):
    """An export that cannot be made as asked (bad output folder, missing input, unrepresentable value)."""


# --------------------------------------------------------------------------- atomic writes


def _atomic_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_png(path: Path, image: np.ndarray) -> None:
    """Write a uint8 (H, W) / (H, W, 3) or uint16 (H, W) image as PNG, atomically."""
    image = np.ascontiguousarray(image)
    if image.dtype == np.uint16:
        pil = Image.fromarray(image)  # mode I;16: a 16-bit grayscale PNG
    elif image.dtype == np.uint8 and image.ndim in (2, 3):
        pil = Image.fromarray(image)
    else:
        raise TypeError(f"{path}: cannot write a {image.dtype} {image.shape} array as PNG")
    buf = io.BytesIO()
    pil.save(buf, format="PNG", compress_level=1)
    _atomic_bytes(path, buf.getvalue())


def write_json(path: Path, obj) -> None:
    _atomic_bytes(path, (json.dumps(obj, indent=1) + "\n").encode())


def write_text(path: Path, text: str) -> None:
    _atomic_bytes(path, text.encode())


def write_pickle(path: Path, obj) -> None:
    _atomic_bytes(path, pickle.dumps(obj, protocol=2))  # protocol 2: NOCS's Python 2/3 readers load it


def copy_file(src: Path, dst: Path) -> None:
    _atomic_bytes(dst, Path(src).read_bytes())


def prepare_output(out: str | Path) -> Path:
    """The export folder: new, or an existing empty folder. Anything else is refused."""
    out = Path(out)
    if out.exists():
        if not out.is_dir():
            raise ExportError(f"{out}: exists and is not a folder; give a new or empty folder as OUT")
        if any(out.iterdir()):
            raise ExportError(f"{out}: folder is not empty; give a new or empty folder as OUT (nothing was written)")
    out.mkdir(parents=True, exist_ok=True)
    return out


def depth_to_uint16(depth_m: np.ndarray, unit_m: float, where: str) -> np.ndarray:
    """(H, W) uint16 depth in units of ``unit_m`` metres (rounded), 0 kept as no return."""
    scaled = np.rint(depth_m.astype(np.float64) / unit_m)
    if scaled.max(initial=0) > 65535:
        raise ExportError(f"{where}: depth {depth_m.max():.3f} m exceeds the uint16 range at "
                          f"{unit_m * 1000:g} mm per unit")
    return scaled.astype(np.uint16)


# --------------------------------------------------------------------------- the source dataset


@dataclasses.dataclass
class Frame:
    """One (scene, view) of the source dataset with what an exporter needs of it.

    Attributes:
        scene, view: indices in the native dataset.
        obs: the view's observation (depth metres, instance_mask, intrinsics, camera_to_world).
        rgb: (H, W, 3) uint8 sRGB, or None when the dataset has no colour.
        truth: every placed instance of the scene in this view, in instance-id order.
        clean_mask: (H, W) int32 ground-truth visible instance ids (no mask noise), 0 = none.
    """

    scene: int
    view: int
    obs: ViewObservation
    rgb: np.ndarray | None
    truth: list[InstanceGroundTruth]
    clean_mask: np.ndarray


class SourceDataset:
    """A native simgen dataset opened for export (observations and ground truth)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if not (self.root / layout.MANIFEST).is_file():
            raise ExportError(f"{self.root}: no {layout.MANIFEST}; DIR must be a dataset made by `simgen generate`")
        self.observations = ObservationReader(self.root)
        self.truth = GroundTruthReader(self.root)
        manifest = self.observations.manifest
        self.recipe = manifest["recipe"]
        self.seed = int(manifest["seed"])
        camera = self.recipe["camera"]
        self.znear = float(camera.get("znear", 0.05))
        self.zfar = float(camera.get("zfar", 5.0))
        self.width, self.height = int(camera["width"]), int(camera["height"])
        self.table = load_dataclass(TableConfig, self.recipe.get("table", {}), f"{self.root / layout.MANIFEST}: recipe.table")
        if not len(self.observations):
            raise ExportError(f"{self.root}: no observation files in {layout.OBSERVATIONS}/")

    @property
    def indices(self) -> list[int]:
        return self.observations.indices

    def has_color(self) -> bool:
        """Whether the observations carry ``view_{v}/rgb`` (checked on the first scene)."""
        with np.load(layout.observation_path(self.root, self.indices[0]), allow_pickle=False) as d:
            return "view_0/rgb" in d.files

    def asset_ids(self) -> list[str]:
        """Sorted ids of the instance models placed in any scene."""
        ids = set()
        for i in self.indices:
            ids.update(str(a) for a in self.truth.scene_arrays(i)["asset_ids"])
        return sorted(ids)

    def frames(self) -> Iterator[Frame]:
        for i in self.indices:
            scene = self.observations.scene(i)
            truth = self.truth.scene_arrays(i)
            for v, obs in enumerate(scene.views):
                rgb = None if obs.rgb is None else np.asarray(obs.rgb, dtype=np.uint8)
                yield Frame(i, v, obs, rgb, self.truth.view(i, v), truth[f"view_{v}/instance_mask_clean"])

    def copy_priors(self, out: Path) -> list[str]:
        """Copy ``priors/<category>.npy`` into ``out/priors``; returns the categories copied."""
        copied = []
        for category in self.observations.categories:
            src = layout.prior_path(self.root, category)
            if src.is_file():
                copy_file(src, Path(out) / layout.PRIORS / src.name)
                copied.append(category)
        return copied


def sidecar_base(src: SourceDataset, fmt: str, split: str, color: bool, depth_unit_mm: float) -> dict:
    """The fields of ``simgen_export.json`` common to both formats (frames are added by the exporter)."""
    obs = src.recipe.get("observation", {})
    return {
        "simgen_export": SIDECAR_VERSION,
        "format": fmt,
        "source": str(src.root.resolve()),
        "recipe_name": src.recipe.get("name"),
        "seed": src.seed,
        "points_per_instance": int(obs.get("points_per_instance", 1024)),
        "min_visible_pixels": int(obs.get("min_visible_pixels", 150)),
        "image_size": [src.width, src.height],
        "depth_unit_mm": depth_unit_mm,
        "color": color,
        "split": split,
        "class_ids": NOCS_CLASS_IDS,
        "frames": [],
    }


def check_color(src: SourceDataset, no_color: bool) -> bool:
    """Whether colour is written; stops when the dataset has none and ``--no-color`` was not given."""
    if no_color:
        return False
    if not src.has_color():
        raise ExportError(
            f"{src.root}: the observations have no colour (view_{{v}}/rgb): the recipe's appearance.enabled is off. "
            f"Generate with `appearance: {{enabled: true}}` in the recipe, or export without colour files with --no-color"
        )
    return True


# --------------------------------------------------------------------------- ground-truth renders


@dataclasses.dataclass
class AmodalMask:
    """One instance rendered alone.

    Attributes:
        mask: (H, W) bool, its silhouette inside the image.
        pixel_count: silhouette pixels including those outside the image (up to the 3x canvas).
        bbox: (x, y, width, height) of the whole silhouette in image pixels (may reach outside
            the image), or (-1, -1, -1, -1) when nothing of it is drawn.
    """

    mask: np.ndarray
    pixel_count: int
    bbox: tuple[int, int, int, int]


def nocs_vertex_colours(vertices: np.ndarray) -> np.ndarray:
    """(V, 4) float32 colours that make a flat render the NOCS map as NOCS stores it.

    NOCS files hold (x + 0.5, y + 0.5, 1 - (z + 0.5)) in (R, G, B): its loader flips z back
    (``coord_map[:, :, 2] = 1 - coord_map[:, :, 2]``).
    """
    c = np.asarray(vertices, dtype=np.float64) + 0.5
    c[:, 2] = 1.0 - c[:, 2]
    return np.column_stack([np.clip(c, 0.0, 1.0), np.ones(len(c))]).astype(np.float32)


class TruthRenderer:
    """pyrender passes over the ground-truth meshes of a dataset's frames (camera frame = OpenCV).

    Uses the offscreen renderer of a ``simgen.render.DepthRenderer`` (which keeps EGL alive for
    other renderers of the process); resizes its viewport for the cropped amodal canvases.
    """

    def __init__(self, src: SourceDataset):
        import pyrender

        from simgen.camera import Intrinsics
        from simgen.render import DepthRenderer, table_and_floor

        self._pyrender = pyrender
        self.src = src
        self._depth_renderer = DepthRenderer(Intrinsics(src.width, src.height), src.table, src.znear, src.zfar)
        self._offscreen = self._depth_renderer.offscreen
        self._coord_meshes: dict[str, object] = {}
        self._plain_meshes: dict[str, object] = {}
        black = [np.zeros((len(m.vertices), 4), np.float32) + [0, 0, 0, 1] for m in table_and_floor(src.table)]
        self._static = [
            pyrender.Mesh([pyrender.Primitive(np.asarray(m.vertices, np.float32), indices=np.asarray(m.faces),
                                              color_0=c, mode=pyrender.constants.GLTF.TRIANGLES)])
            for m, c in zip(table_and_floor(src.table), black)
        ]
        self._prime_flat_program()

    def _prime_flat_program(self) -> None:
        """Set the flat shader's material colour once, so that FLAT | SEG passes draw vertex colours.

        A FLAT | SEG pass runs the flat (unlit vertex colour) shader without multisampling (which
        would blend colours across silhouettes), but pyrender binds no material uniforms under SEG,
        leaving the base colour factor at 0. One FLAT pass sets it to the default white in the
        shared program (cached by shader and defines: every coloured primitive here has positions
        and colours only), and GL keeps a program's uniforms.
        """
        pr = self._pyrender
        tri = pr.Mesh([pr.Primitive(np.array([[0, 0, -1], [1, 0, -1], [0, 1, -1]], np.float32),
                                    indices=np.array([[0, 1, 2]]), color_0=np.ones((3, 4), np.float32),
                                    mode=pr.constants.GLTF.TRIANGLES)])
        scene = pr.Scene(bg_color=[0, 0, 0, 0], ambient_light=[0, 0, 0])
        scene.add(tri)
        scene.add(pr.IntrinsicsCamera(10, 10, 8, 8, znear=0.01, zfar=10))
        self._offscreen.viewport_width, self._offscreen.viewport_height = 16, 16
        self._offscreen.render(scene, flags=pr.RenderFlags.FLAT)

    def close(self) -> None:
        self._depth_renderer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # meshes: NOCS-frame geometry scaled to metres at add time (node poses stay rigid)
    def _mesh(self, asset_id: str, coloured: bool):
        cache = self._coord_meshes if coloured else self._plain_meshes
        if asset_id not in cache:
            pr = self._pyrender
            asset = self.src.truth.asset(asset_id)
            v = np.asarray(asset.mesh.vertices, dtype=np.float64)
            prim = pr.Primitive(
                (v * asset.metric_scale).astype(np.float32), indices=np.asarray(asset.mesh.faces, dtype=np.int32),
                color_0=nocs_vertex_colours(v) if coloured else None, mode=pr.constants.GLTF.TRIANGLES,
            )
            cache[asset_id] = pr.Mesh([prim])
        return cache[asset_id]

    def _camera(self, K: np.ndarray, du: float = 0.0, dv: float = 0.0):
        from simgen.transforms import OPENCV_TO_OPENGL

        # OpenGL samples pixel (u, v) at (u + 0.5, v + 0.5), OpenCV puts its centre at (u, v).
        cam = self._pyrender.IntrinsicsCamera(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]) - du + 0.5,
                                              float(K[1, 2]) - dv + 0.5, znear=self.src.znear, zfar=self.src.zfar)
        return cam, OPENCV_TO_OPENGL

    @staticmethod
    def _pose(inst: InstanceGroundTruth) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = inst.rotation
        T[:3, 3] = inst.translation
        return T

    def coord_map(self, frame: Frame) -> np.ndarray:
        """(H, W, 3) uint8 NOCS map of the visible ground-truth surface, in NOCS's file encoding
        (see ``nocs_vertex_colours``); black where the table, the floor or nothing is seen."""
        pr = self._pyrender
        K = frame.obs.intrinsics
        world_to_cam = np.linalg.inv(frame.obs.camera_to_world.astype(np.float64))
        scene = pr.Scene(bg_color=[0, 0, 0, 0], ambient_light=[0, 0, 0])
        nodes = [scene.add(mesh, pose=world_to_cam) for mesh in self._static]  # occluders, drawn black
        nodes += [scene.add(self._mesh(inst.asset_id, True), pose=self._pose(inst)) for inst in frame.truth]
        cam, pose = self._camera(K)
        scene.add(cam, pose=pose)
        self._offscreen.viewport_width, self._offscreen.viewport_height = self.src.width, self.src.height
        # FLAT | SEG: the flat (unlit vertex colour) shader, without multisampling, only mapped nodes
        coord, _ = self._offscreen.render(scene, flags=pr.RenderFlags.FLAT | pr.RenderFlags.SEG,
                                          seg_node_map={n: (0, 0, 0) for n in nodes})
        if not coord.any() and any(t.visible_pixels > 0 for t in frame.truth):
            raise RuntimeError("the flat pass drew no vertex colours (pyrender's FLAT | SEG shader state changed?)")
        return np.ascontiguousarray(coord, dtype=np.uint8)

    def amodal_masks(self, frame: Frame) -> dict[int, AmodalMask]:
        """Each instance of the frame rendered alone, by instance id."""
        pr = self._pyrender
        K = frame.obs.intrinsics.astype(np.float64)
        W, H = self.src.width, self.src.height
        out = {}
        for inst in frame.truth:
            asset = self.src.truth.asset(inst.asset_id)
            p = (np.asarray(asset.mesh.vertices) * inst.scale) @ inst.rotation.T.astype(np.float64) + inst.translation
            if p[:, 2].min() > self.src.znear:
                u = K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2]
                v = K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]
                u0, u1 = int(np.floor(u.min())) - 2, int(np.ceil(u.max())) + 2
                v0, v1 = int(np.floor(v.min())) - 2, int(np.ceil(v.max())) + 2
            else:  # reaches behind the near plane: the whole canvas
                u0, u1, v0, v1 = -W, 2 * W - 1, -H, 2 * H - 1
            u0, u1 = max(u0, -W), min(u1, 2 * W - 1)
            v0, v1 = max(v0, -H), min(v1, 2 * H - 1)
            mask = np.zeros((H, W), dtype=bool)
            if u1 < u0 or v1 < v0:
                out[inst.instance_id] = AmodalMask(mask, 0, (-1, -1, -1, -1))
                continue
            scene = pr.Scene(bg_color=[0, 0, 0, 0], ambient_light=[0, 0, 0])
            node = scene.add(self._mesh(inst.asset_id, False), pose=self._pose(inst))
            cam, pose = self._camera(K, u0, v0)
            scene.add(cam, pose=pose)
            self._offscreen.viewport_width, self._offscreen.viewport_height = u1 - u0 + 1, v1 - v0 + 1
            seg, _ = self._offscreen.render(scene, flags=pr.RenderFlags.SEG, seg_node_map={node: (255, 0, 0)})
            canvas = seg[..., 0] > 0
            rows, cols = np.nonzero(canvas)
            if not len(rows):
                out[inst.instance_id] = AmodalMask(mask, 0, (-1, -1, -1, -1))
                continue
            # paste the canvas part that lies inside the image
            iu0, iu1, iv0, iv1 = max(u0, 0), min(u1, W - 1), max(v0, 0), min(v1, H - 1)
            if iu0 <= iu1 and iv0 <= iv1:
                mask[iv0:iv1 + 1, iu0:iu1 + 1] = canvas[iv0 - v0:iv1 - v0 + 1, iu0 - u0:iu1 - u0 + 1]
            xs, ys = cols + u0, rows + v0
            bbox = (int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1))
            out[inst.instance_id] = AmodalMask(mask, int(len(rows)), bbox)
        self._offscreen.viewport_width, self._offscreen.viewport_height = W, H
        return out


def progress_bar(total: int, desc: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="frame", disable=not enabled)


def remove_partial(out: Path) -> None:
    """Empty an export folder left half-written by a failure (it was new or empty before this run),
    so that the same command can be run again."""
    out = Path(out)
    for child in out.iterdir() if out.is_dir() else ():
        shutil.rmtree(child) if child.is_dir() else child.unlink()
