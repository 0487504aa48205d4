"""Export a native dataset in the NOCS layout (REAL275 as published; docs/formats.md).

    OUT/real/<split>/scene_<i>/<vvvv>_color.png   RGB (not with --no-color)
    OUT/real/<split>/scene_<i>/<vvvv>_depth.png   uint16 z-depth in mm, 0 = no return
    OUT/real/<split>/scene_<i>/<vvvv>_mask.png    8-bit instance ids, 255 = background
    OUT/real/<split>/scene_<i>/<vvvv>_coord.png   NOCS map (R, G, B) = (x + .5, y + .5, .5 - z)
    OUT/real/<split>/scene_<i>/<vvvv>_meta.txt    "inst_id class_id model_name" per placed instance
    OUT/gts/real_<split>/results_real_<split>_scene_<i>_<vvvv>.pkl   ground truth for NOCS's evaluation
    OUT/obj_models/real_<split>/<model_name>.obj  instance model, metres, NOCS frame; .txt its extents
    OUT/priors/<category>.npy, OUT/simgen_export.json

Scene i of the dataset is folder ``scene_<i>``, view v its frame ``<v:04d>``. NOCS reads
``_mask.png`` with ``cv2.imread(path)[:, :, 2]`` and ``_coord.png`` with
``cv2.imread(path)[:, :, (2, 1, 0)] / 255`` then ``z = 1 - z``: a grayscale mask and an RGB coord
map written as here read back as our ids and NOCS coordinates + 0.5.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from simgen.dataset.export_common import (
    NOCS_CLASS_IDS, SIDECAR, ExportError, SourceDataset, TruthRenderer, check_color, depth_to_uint16,
    progress_bar, prepare_output, remove_partial, sidecar_base, write_json, write_pickle, write_png, write_text,
)

#: NOCS depth unit: 1 mm.
DEPTH_UNIT_M = 0.001
BACKGROUND_ID = 255


@dataclasses.dataclass(frozen=True)
class ExportSummary:
    format: str
    out: Path
    scenes: int
    frames: int
    models: int
    seconds: float  # all of it
    frame_seconds: float  # the frames alone (without start-up, models, priors)
    color: bool

    def text(self) -> str:
        per = 1000 * self.frame_seconds / max(self.frames, 1)
        colour = "with colour" if self.color else "without colour (--no-color)"
        return (f"exported {self.frames} frames of {self.scenes} scenes and {self.models} models to {self.out} "
                f"in the {self.format.upper()} layout, {colour}, in {self.seconds:.1f} s "
                f"({per:.0f} ms per frame after {self.seconds - self.frame_seconds:.1f} s of start-up and models)")


def frame_stem(split: str, scene: int, view: int) -> str:
    """Path of a frame relative to OUT, without the ``_color.png``-style suffix."""
    return f"real/{split}/scene_{scene}/{view:04d}"


def gt_pickle_path(split: str, scene: int, view: int) -> str:
    """NOCS's own naming (detect_eval.py): gts/<data>/results_<data>_<scene folder>_<image>.pkl."""
    data = f"real_{split}"
    return f"gts/{data}/results_{data}_scene_{scene}_{view:04d}.pkl"


def nocs_bboxes(mask: np.ndarray, ids: list[int]) -> np.ndarray:
    """(N, 4) int32 boxes (y1, x1, y2, x2), y2 and x2 exclusive, as NOCS's ``utils.extract_bboxes``."""
    boxes = np.zeros((len(ids), 4), dtype=np.int32)
    for k, i in enumerate(ids):
        rows, cols = np.nonzero(mask == i)
        if len(rows):
            boxes[k] = [rows.min(), cols.min(), rows.max() + 1, cols.max() + 1]
    return boxes


def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Wavefront OBJ with single spaces (NOCS's ``load_mesh`` splits lines on ' ')."""
    lines = [f"# simgen instance model, metres, NOCS frame (y up, bounding-box centre at the origin)"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    write_text(path, "\n".join(lines) + "\n")


def export_nocs(source: str | Path, out: str | Path, split: str = "test", no_color: bool = False,
                progress: bool = True) -> ExportSummary:
    """Write the dataset at ``source`` into the new or empty folder ``out`` in the NOCS layout.

    Raises ExportError naming the input at fault (no colour without ``no_color``, a non-empty
    ``out``, ids the format cannot hold); a failed export leaves ``out`` empty.
    """
    if split not in ("train", "test"):
        raise ExportError(f"split {split!r}: NOCS has real/train and real/test; give train or test")
    src = SourceDataset(source)
    color = check_color(src, no_color)
    out = prepare_output(out)
    t0 = time.perf_counter()
    try:
        summary = _export(src, out, split, color, progress)
    except BaseException:
        remove_partial(out)
        raise
    return dataclasses.replace(summary, seconds=time.perf_counter() - t0)


def _export(src: SourceDataset, out: Path, split: str, color: bool, progress: bool) -> ExportSummary:
    assets = src.asset_ids()
    model_dir = out / "obj_models" / f"real_{split}"
    for asset_id in assets:
        asset = src.truth.asset(asset_id)
        v = np.asarray(asset.mesh.vertices, dtype=np.float64) * asset.metric_scale
        write_obj(model_dir / f"{asset_id}.obj", v, np.asarray(asset.mesh.faces))
        write_text(model_dir / f"{asset_id}.txt", " ".join(f"{e:.6f}" for e in v.max(0) - v.min(0)) + "\n")

    sidecar = sidecar_base(src, "nocs", split, color, DEPTH_UNIT_M * 1000)
    sidecar["layout"] = {"frame": "real/<split>/scene_<i>/<view:04d>_{color,depth,mask,coord}.png, _meta.txt",
                         "gt": "gts/real_<split>/results_real_<split>_scene_<i>_<view:04d>.pkl",
                         "models": "obj_models/real_<split>/<model_name>.obj (metres) and .txt (extents, metres)"}
    total = len(src.indices) * int(src.recipe["camera"].get("views", 1))
    image_id = 0
    with TruthRenderer(src) as renderer, progress_bar(total, "export nocs", progress) as bar:
        t_frames = time.perf_counter()
        for frame in src.frames():
            stem = frame_stem(split, frame.scene, frame.view)
            where = f"{src.root}: scene {frame.scene} view {frame.view}"
            ids = [t.instance_id for t in frame.truth]
            if ids != list(range(1, len(ids) + 1)):
                raise ExportError(f"{where}: instance ids {ids} are not 1..M in order (NOCS reads model sizes by id)")
            if len(ids) >= BACKGROUND_ID:
                raise ExportError(f"{where}: {len(ids)} instances; NOCS masks hold ids below {BACKGROUND_ID}")
            mask = frame.obs.instance_mask
            mask_png = np.where(mask > 0, mask, BACKGROUND_ID).astype(np.uint8)
            coord = renderer.coord_map(frame)

            if color:
                if frame.rgb is None:
                    raise ExportError(f"{where}: no view_{frame.view}/rgb although the first scene has colour")
                write_png(out / f"{stem}_color.png", frame.rgb)
            write_png(out / f"{stem}_depth.png", depth_to_uint16(frame.obs.depth, DEPTH_UNIT_M, where))
            write_png(out / f"{stem}_mask.png", mask_png)
            write_png(out / f"{stem}_coord.png", coord)
            write_text(out / f"{stem}_meta.txt", "".join(
                f"{t.instance_id} {NOCS_CLASS_IDS[t.category]} {t.asset_id}\n" for t in frame.truth))

            # NOCS's load_mask keeps the ids present in the mask, in increasing order: so do the pickles
            present = [int(i) for i in np.unique(mask) if i > 0]
            by_id = {t.instance_id: t for t in frame.truth}
            insts = [by_id[i] for i in present]
            RTs = np.tile(np.eye(4), (len(insts), 1, 1))
            for k, t in enumerate(insts):
                RTs[k, :3, :3] = t.scale * t.rotation.astype(np.float64)
                RTs[k, :3, 3] = t.translation
            handle = np.array([0 if (t.category == "mug" and not t.handle_visible) else 1 for t in insts], dtype=np.int32)
            write_pickle(out / gt_pickle_path(split, frame.scene, frame.view), {
                "image_id": image_id,
                "image_path": stem,
                "gt_class_ids": np.array([NOCS_CLASS_IDS[t.category] for t in insts], dtype=np.int32),
                "gt_bboxes": nocs_bboxes(mask, present),
                "gt_RTs": RTs,
                "gt_scales": np.array([t.size for t in insts], dtype=np.float32).reshape(-1, 3),
                "gt_handle_visibility": handle,
                "handle_visibility": handle,  # the key NOCS's detect_eval.py reads from gts/
                "gt_instance_ids": np.array(present, dtype=np.int32),  # simgen addition
            })
            sidecar["frames"].append({
                "scene": frame.scene, "view": frame.view, "image_id": image_id, "path": stem,
                "intrinsics": frame.obs.intrinsics.astype(float).tolist(),
                "camera_to_world": frame.obs.camera_to_world.astype(float).tolist(),
                "instance_ids": ids,
            })
            image_id += 1
            bar.update()
        t_frames = time.perf_counter() - t_frames
    sidecar["priors"] = src.copy_priors(out)
    write_json(out / SIDECAR, sidecar)  # last: its presence marks a finished export
    return ExportSummary("nocs", out, len(src.indices), image_id, len(assets), 0.0, t_frames, color)
