"""Export a native dataset in the BOP-scenewise layout (bop_toolkit docs/bop_datasets_format.md).

    OUT/camera.json, OUT/dataset_info.md, OUT/test_targets_bop19.json
    OUT/models/obj_<obj_id:06d>.ply        instance models, mm, ASCII with vertex normals
    OUT/models/models_info.json            diameter, min/size x y z, continuous y symmetries
    OUT/<split>/<scene:06d>/scene_camera.json   cam_K, depth_scale, cam_R_w2c, cam_t_w2c (mm)
    OUT/<split>/<scene:06d>/scene_gt.json       obj_id, cam_R_m2c (row-major), cam_t_m2c (mm)
    OUT/<split>/<scene:06d>/scene_gt_info.json  bbox_obj, bbox_visib, px_count_*, visib_fract
    OUT/<split>/<scene:06d>/{rgb,depth}/<view:06d>.png
    OUT/<split>/<scene:06d>/{mask,mask_visib}/<view:06d>_<gt:06d>.png
    OUT/priors/<category>.npy, OUT/simgen_export.json

Scene i is ``<i:06d>``, view v its image ``<v:06d>``. Each instance model (asset) is one obj_id;
a model is the NOCS-frame mesh times its metric scale, in mm, so ``p_cam[mm] = R p_model + t``
with R the NOCS rotation and t = 1000 t[m]. Models keep the NOCS frame (y up; BOP's convention
is z up), which is why the symmetries of bottle, bowl and can are about y.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull

from simgen.dataset.export_common import (
    NOCS_CLASS_IDS, SIDECAR, Y_SYMMETRIC, ExportError, SourceDataset, TruthRenderer, check_color,
    depth_to_uint16, progress_bar, prepare_output, remove_partial, sidecar_base, write_json, write_png, write_text,
)
from simgen.dataset.export_nocs import ExportSummary

#: Default depth_scale: stored value * 0.1 = mm (0.1 mm steps, up to 6.5 m).
DEFAULT_DEPTH_SCALE = 0.1


def write_ply(path: Path, vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray) -> None:
    """ASCII PLY as bop_toolkit's ``inout.save_ply`` writes (x y z nx ny nz, triangle faces)."""
    header = (f"ply\nformat ascii 1.0\ncomment simgen instance model, mm, NOCS frame (y up)\n"
              f"element vertex {len(vertices)}\nproperty float x\nproperty float y\nproperty float z\n"
              f"property float nx\nproperty float ny\nproperty float nz\n"
              f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    rows = [f"{x:.5f} {y:.5f} {z:.5f} {a:.5f} {b:.5f} {c:.5f}" for (x, y, z), (a, b, c) in zip(vertices, normals)]
    rows += [f"3 {a} {b} {c}" for a, b, c in faces]
    write_text(path, header + "\n".join(rows) + "\n")


def model_info(vertices_mm: np.ndarray, category: str) -> dict:
    """models_info.json entry: bounding box and diameter (largest vertex distance) in mm."""
    lo, hi = vertices_mm.min(0), vertices_mm.max(0)
    hull = vertices_mm[ConvexHull(vertices_mm).vertices] if len(vertices_mm) > 3 else vertices_mm  # the farthest pair is on it
    d = np.sqrt(((hull[:, None, :] - hull[None, :, :]) ** 2).sum(-1)).max()
    info = {"diameter": float(d), "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
            "size_x": float(hi[0] - lo[0]), "size_y": float(hi[1] - lo[1]), "size_z": float(hi[2] - lo[2])}
    if category in Y_SYMMETRIC:
        info["symmetries_continuous"] = [{"axis": [0, 1, 0], "offset": [0, 0, 0]}]
    return info


def _bbox(mask: np.ndarray) -> list[int]:
    rows, cols = np.nonzero(mask)
    if not len(rows):
        return [-1, -1, -1, -1]
    return [int(cols.min()), int(rows.min()), int(cols.max() - cols.min() + 1), int(rows.max() - rows.min() + 1)]


def _flat(a: np.ndarray, factor: float = 1.0) -> list[float]:
    return [float(x) * factor for x in np.asarray(a, dtype=np.float64).reshape(-1)]


def export_bop(source: str | Path, out: str | Path, split: str = "test", no_color: bool = False,
               depth_scale: float = DEFAULT_DEPTH_SCALE, progress: bool = True) -> ExportSummary:
    """Write the dataset at ``source`` into the new or empty folder ``out`` in the BOP-scenewise layout.

    ``depth_scale``: mm per stored depth unit (BOP's meaning). Raises ExportError naming the input
    at fault; a failed export leaves ``out`` empty.
    """
    if split not in ("train", "val", "test"):
        raise ExportError(f"split {split!r}: BOP splits are train, val and test")
    if not depth_scale > 0:
        raise ExportError(f"depth scale {depth_scale!r}: must be a positive number of mm per unit")
    src = SourceDataset(source)
    color = check_color(src, no_color)
    out = prepare_output(out)
    t0 = time.perf_counter()
    try:
        summary = _export(src, out, split, color, float(depth_scale), progress)
    except BaseException:
        remove_partial(out)
        raise
    return dataclasses.replace(summary, seconds=time.perf_counter() - t0)


def _export(src: SourceDataset, out: Path, split: str, color: bool, depth_scale: float, progress: bool) -> ExportSummary:
    assets = src.asset_ids()
    obj_ids = {a: k + 1 for k, a in enumerate(assets)}
    models_info = {}
    for asset_id, obj_id in obj_ids.items():
        asset = src.truth.asset(asset_id)
        mesh = asset.mesh
        v = np.asarray(mesh.vertices, dtype=np.float64) * asset.metric_scale * 1000.0
        write_ply(out / "models" / f"obj_{obj_id:06d}.ply", v, np.asarray(mesh.vertex_normals), np.asarray(mesh.faces))
        models_info[str(obj_id)] = model_info(v, asset.category)
    write_json(out / "models" / "models_info.json", models_info)

    K0 = None
    sidecar = sidecar_base(src, "bop", split, color, depth_scale)
    sidecar["obj_ids"] = {str(o): a for a, o in obj_ids.items()}
    sidecar["obj_categories"] = {str(o): src.truth.asset(a).category for a, o in obj_ids.items()}
    targets = []
    total = len(src.indices) * int(src.recipe["camera"].get("views", 1))
    scene_files: dict[str, dict] = {}
    current = None
    frames = 0

    def flush(scene):
        d = out / split / f"{scene:06d}"
        for name, content in scene_files.items():
            write_json(d / f"{name}.json", content)

    with TruthRenderer(src) as renderer, progress_bar(total, "export bop", progress) as bar:
        t_frames = time.perf_counter()
        for frame in src.frames():
            if frame.scene != current:
                if current is not None:
                    flush(current)
                current = frame.scene
                scene_files = {"scene_camera": {}, "scene_gt": {}, "scene_gt_info": {}}
            where = f"{src.root}: scene {frame.scene} view {frame.view}"
            d = out / split / f"{frame.scene:06d}"
            im = f"{frame.view:06d}"
            K = frame.obs.intrinsics.astype(np.float64)
            K0 = K if K0 is None else K0
            world_to_cam = np.linalg.inv(frame.obs.camera_to_world.astype(np.float64))
            depth = frame.obs.depth
            if color:
                if frame.rgb is None:
                    raise ExportError(f"{where}: no view_{frame.view}/rgb although the first scene has colour")
                write_png(d / "rgb" / f"{im}.png", frame.rgb)
            write_png(d / "depth" / f"{im}.png", depth_to_uint16(depth, depth_scale / 1000.0, where))

            amodal = renderer.amodal_masks(frame)
            gts, infos = [], []
            for gt_id, inst in enumerate(frame.truth):
                a = amodal[inst.instance_id]
                visib = frame.obs.instance_mask == inst.instance_id
                write_png(d / "mask" / f"{im}_{gt_id:06d}.png", (a.mask * 255).astype(np.uint8))
                write_png(d / "mask_visib" / f"{im}_{gt_id:06d}.png", (visib * 255).astype(np.uint8))
                # the visible statistics are ground truth: of the clean visible mask (mask_visib/ holds the
                # observed one, which differs only when the recipe adds mask noise)
                clean = frame.clean_mask == inst.instance_id
                px_visib = int(np.count_nonzero(clean))
                gts.append({"cam_R_m2c": _flat(inst.rotation), "cam_t_m2c": _flat(inst.translation, 1000.0),
                            "obj_id": obj_ids[inst.asset_id],
                            # not BOP (its symmetries are per model): a mug is symmetric when this is false
                            "handle_visible": bool(inst.handle_visible)})
                infos.append({
                    # as bop_toolkit's calc_gt_info.py: boxes (x, y, w, h), -1 when nothing is visible
                    "bbox_obj": list(a.bbox) if px_visib > 0 else [-1, -1, -1, -1],
                    "bbox_visib": _bbox(clean),
                    "px_count_all": a.pixel_count,
                    "px_count_valid": int(np.count_nonzero(a.mask & (depth > 0))),
                    "px_count_visib": px_visib,
                    "visib_fract": px_visib / a.pixel_count if a.pixel_count else 0.0,
                })
            scene_files["scene_camera"][str(frame.view)] = {
                "cam_K": _flat(K), "depth_scale": depth_scale,
                "cam_R_w2c": _flat(world_to_cam[:3, :3]), "cam_t_w2c": _flat(world_to_cam[:3, 3], 1000.0),
            }
            scene_files["scene_gt"][str(frame.view)] = gts
            scene_files["scene_gt_info"][str(frame.view)] = infos
            counts: dict[int, int] = {}
            for inst in frame.truth:
                if inst.observed:
                    counts[obj_ids[inst.asset_id]] = counts.get(obj_ids[inst.asset_id], 0) + 1
            targets += [{"im_id": frame.view, "inst_count": n, "obj_id": o, "scene_id": frame.scene}
                        for o, n in sorted(counts.items())]
            sidecar["frames"].append({
                "scene": frame.scene, "view": frame.view, "path": f"{split}/{frame.scene:06d}", "im_id": frame.view,
                "intrinsics": K.tolist(), "camera_to_world": frame.obs.camera_to_world.astype(float).tolist(),
                "instance_ids": [t.instance_id for t in frame.truth],  # gt_id k is instance_ids[k]
                "instance_obj_ids": [obj_ids[t.asset_id] for t in frame.truth],
                "instance_categories": [t.category for t in frame.truth],
            })
            frames += 1
            bar.update()
        if current is not None:
            flush(current)
        t_frames = time.perf_counter() - t_frames

    if K0 is None:
        raise ExportError(f"{src.root}: no frames to export")
    write_json(out / "camera.json", {"cx": K0[0, 2], "cy": K0[1, 2], "fx": K0[0, 0], "fy": K0[1, 1],
                                     "width": src.width, "height": src.height, "depth_scale": depth_scale})
    write_json(out / "test_targets_bop19.json", targets)
    write_text(out / "dataset_info.md", (
        f"# simgen export (BOP-scenewise)\n\nSource: {src.root.resolve()} (recipe {src.recipe.get('name')!r}, "
        f"seed {src.seed}).\nModels: one per simgen instance model, mm, NOCS frame (y up, bounding-box centre at "
        f"the origin); obj_id -> model and category in simgen_export.json.\nDepth: uint16, mm = value * "
        f"{depth_scale:g}. mask_visib: the observation's instance mask (what a detector gives); mask: the model "
        f"rendered alone.\ntest_targets_bop19.json: the instances simgen counts as observed "
        f"(at least {sidecar['min_visible_pixels']} valid pixels).\nClass ids (NOCS): {NOCS_CLASS_IDS}.\n"))
    sidecar["priors"] = src.copy_priors(out)
    write_json(out / SIDECAR, sidecar)  # last: its presence marks a finished export
    return ExportSummary("bop", out, len(src.indices), frames, len(assets), 0.0, t_frames, color)
