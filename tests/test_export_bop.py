"""`simgen export --format bop`, checked by a reader written from the BOP format's specification
(bop_toolkit docs/bop_datasets_format.md, scripts/calc_gt_info.py, scripts/calc_model_info.py),
not from the exporter: JSON and PNG opened with json/PIL, the PLY models parsed here, and the
models' surfaces ray-cast through OpenCV pixel centres with Open3D (not the exporter's renderer).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image
from scipy.ndimage import binary_dilation
from scipy.spatial.distance import pdist



@pytest.fixture(scope="module")
def source(tmp_path_factory, cache_dir):
    from test_export_nocs import export_source  # the same small dataset as the NOCS tests

    return export_source(tmp_path_factory, cache_dir)


@pytest.fixture(scope="module")
def exported(source, tmp_path_factory):
    from simgen.cli import main

    out = tmp_path_factory.mktemp("bop_out") / "bop"
    assert main(["export", "--format", "bop", str(source), str(out)]) == 0
    return out


# ---- a BOP reader, from the specification ----------------------------------------------------


def load_json(path):
    return json.loads(path.read_text())


def load_ply(path):
    """Vertices (V, 3) and triangles (F, 3) of an ASCII PLY with 'element vertex'/'element face'."""
    lines = path.read_text().splitlines()
    assert lines[0] == "ply" and lines[1] == "format ascii 1.0"
    end = lines.index("end_header")
    nv = next(int(line.split()[-1]) for line in lines[:end] if line.startswith("element vertex"))
    nf = next(int(line.split()[-1]) for line in lines[:end] if line.startswith("element face"))
    props = [line.split()[-1] for line in lines[:end] if line.startswith("property float")]
    assert props[:3] == ["x", "y", "z"] and {"nx", "ny", "nz"} <= set(props)  # BOP: models carry normals
    v = np.array([[float(x) for x in line.split()] for line in lines[end + 1:end + 1 + nv]])
    f = np.array([[int(x) for x in line.split()] for line in lines[end + 1 + nv:end + 1 + nv + nf]])
    assert (f[:, 0] == 3).all()
    return v[:, :3], f[:, 1:]


def raycast(vertices_cam_mm, faces, K, width, height):
    """z-depth (mm) of a mesh at every OpenCV pixel centre (u, v), 0 where the ray misses."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices_cam_mm.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)  # z = 1: t_hit is z
    rays = np.concatenate([np.zeros_like(d), d], -1).reshape(-1, 6)
    t = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy().reshape(height, width)
    return np.where(np.isfinite(t), t, 0.0)


def read_mask(path):
    m = np.array(Image.open(path))
    assert m.dtype == np.uint8 and m.ndim == 2 and set(np.unique(m)) <= {0, 255}
    return m > 0


# ---- tests ----------------------------------------------------------------------------------


def test_bop_poses_models_masks_and_depth_agree(exported):
    """Models in the gt poses project into mask/, their surfaces match the depth inside
    mask_visib/, and scene_gt_info holds what calc_gt_info.py would compute."""
    models_info = load_json(exported / "models" / "models_info.json")
    models = {int(k): load_ply(exported / "models" / f"obj_{int(k):06d}.ply") for k in models_info}
    camera = load_json(exported / "camera.json")
    W, H = camera["width"], camera["height"]
    checked = 0
    for scene_dir in sorted((exported / "test").iterdir()):
        cams = load_json(scene_dir / "scene_camera.json")
        gts = load_json(scene_dir / "scene_gt.json")
        infos = load_json(scene_dir / "scene_gt_info.json")
        assert sorted(cams) == sorted(gts) == sorted(infos) == ["0", "1"]
        for im_id, cam in cams.items():
            K = np.array(cam["cam_K"]).reshape(3, 3)
            depth = np.array(Image.open(scene_dir / "depth" / f"{int(im_id):06d}.png"))
            assert depth.dtype == np.uint16
            depth_mm = depth * cam["depth_scale"]
            for gt_id, (gt, info) in enumerate(zip(gts[im_id], infos[im_id])):
                R = np.array(gt["cam_R_m2c"]).reshape(3, 3)
                t = np.array(gt["cam_t_m2c"])
                np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)
                verts, faces = models[gt["obj_id"]]
                p = verts @ R.T + t  # mm, camera frame
                mask = read_mask(scene_dir / "mask" / f"{int(im_id):06d}_{gt_id:06d}.png")
                visib = read_mask(scene_dir / "mask_visib" / f"{int(im_id):06d}_{gt_id:06d}.png")
                # vertices projected with K land in the amodal mask (within a pixel: many vertices lie
                # on the silhouette's rim, where rounding falls either side)
                uv = p[:, :2] / p[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
                px = np.rint(uv).astype(int)
                inside = (px[:, 0] >= 0) & (px[:, 0] < W) & (px[:, 1] >= 0) & (px[:, 1] < H)
                if inside.any():
                    assert binary_dilation(mask, np.ones((3, 3), bool))[px[inside, 1], px[inside, 0]].all()
                # the amodal mask is the model's silhouette ray-cast alone
                surface = raycast(p, faces, K, W, H)
                sil = surface > 0
                iou = (sil & mask).sum() / max((sil | mask).sum(), 1)
                assert iou > 0.99 or (sil ^ mask).sum() <= 2, (scene_dir.name, im_id, gt_id, iou)
                # the depth inside mask_visib is that surface (clean sensor), to its 0.1 mm steps
                both = visib & sil & (depth_mm > 0)
                if both.sum() > 50:
                    err = np.abs(depth_mm[both] - surface[both])
                    assert np.median(err) < 0.2 and np.percentile(err, 95) < 2.0, (np.median(err), err.max())
                    checked += 1
                # scene_gt_info as calc_gt_info.py defines it
                assert info["px_count_visib"] == visib.sum()
                assert info["px_count_valid"] == (mask & (depth_mm > 0)).sum()
                assert info["px_count_all"] >= mask.sum()
                if inside.all():  # not truncated: all of the silhouette is in the image
                    assert info["px_count_all"] == mask.sum()
                assert info["visib_fract"] == pytest.approx(
                    info["px_count_visib"] / info["px_count_all"] if info["px_count_all"] else 0.0)
                if visib.any():
                    rows, cols = np.nonzero(visib)
                    assert info["bbox_visib"] == [cols.min(), rows.min(), cols.max() - cols.min() + 1,
                                                  rows.max() - rows.min() + 1]
                    rows, cols = np.nonzero(mask)
                    if inside.all():
                        assert info["bbox_obj"] == [cols.min(), rows.min(), cols.max() - cols.min() + 1,
                                                    rows.max() - rows.min() + 1]
                else:
                    assert info["bbox_visib"] == [-1, -1, -1, -1]
    assert checked >= 4


def test_bop_matches_the_native_dataset(exported, source):
    """Units, frames and ids mean what the native dataset says."""
    from simgen.dataset.ground_truth_reader import GroundTruthReader
    from simgen.dataset.npz import read_npz

    side = load_json(exported / "simgen_export.json")
    assert side["format"] == "bop" and side["color"] is True and side["depth_unit_mm"] == 0.1
    truth = GroundTruthReader(source)
    models_info = load_json(exported / "models" / "models_info.json")
    assert set(side["obj_ids"]) == set(models_info)
    for obj_id, info in models_info.items():
        asset = truth.asset(side["obj_ids"][obj_id])
        verts, _ = load_ply(exported / "models" / f"obj_{int(obj_id):06d}.ply")
        np.testing.assert_allclose(verts, np.asarray(asset.mesh.vertices) * asset.metric_scale * 1000, atol=1e-3)
        assert info["diameter"] == pytest.approx(pdist(verts).max(), abs=1e-3)  # largest vertex distance
        for axis, key in enumerate("xyz"):
            assert info[f"min_{key}"] == pytest.approx(verts[:, axis].min(), abs=1e-3)
            assert info[f"size_{key}"] == pytest.approx(np.ptp(verts[:, axis]), abs=1e-3)
        symmetric = asset.category in ("bottle", "bowl", "can")
        assert ("symmetries_continuous" in info) == symmetric
        if symmetric:
            assert info["symmetries_continuous"] == [{"axis": [0, 1, 0], "offset": [0, 0, 0]}]
    for f in side["frames"]:
        scene_dir = exported / f["path"]
        im = str(f["im_id"])
        assert f["path"] == f"test/{f['scene']:06d}" and f["im_id"] == f["view"]
        obs = read_npz(source / "observations" / f"scene_{f['scene']:06d}.npz")
        v = f"view_{f['view']}/"
        cam = load_json(scene_dir / "scene_camera.json")[im]
        np.testing.assert_allclose(np.array(cam["cam_K"]).reshape(3, 3), obs[v + "intrinsics"], atol=1e-4)
        np.testing.assert_array_equal(np.array(Image.open(scene_dir / "rgb" / f"{f['im_id']:06d}.png")), obs[v + "rgb"])
        depth = np.array(Image.open(scene_dir / "depth" / f"{f['im_id']:06d}.png"))
        np.testing.assert_allclose(depth * cam["depth_scale"], obs[v + "depth"] * 1000, atol=cam["depth_scale"] / 2 + 1e-3)
        # world: the camera pose from cam_R_w2c / cam_t_w2c (mm) is the dataset's camera_to_world
        w2c = np.eye(4)
        w2c[:3, :3] = np.array(cam["cam_R_w2c"]).reshape(3, 3)
        w2c[:3, 3] = np.array(cam["cam_t_w2c"]) / 1000
        np.testing.assert_allclose(np.linalg.inv(w2c), obs[v + "camera_to_world"], atol=1e-4)
        insts = truth.view(f["scene"], f["view"])
        gts = load_json(scene_dir / "scene_gt.json")[im]
        infos = load_json(scene_dir / "scene_gt_info.json")[im]
        assert len(gts) == len(insts) == len(f["instance_ids"])
        for gt_id, (gt, inst) in enumerate(zip(gts, insts)):
            assert side["obj_ids"][str(gt["obj_id"])] == inst.asset_id and f["instance_ids"][gt_id] == inst.instance_id
            np.testing.assert_allclose(np.array(gt["cam_R_m2c"]).reshape(3, 3), inst.rotation, atol=1e-6)
            np.testing.assert_allclose(np.array(gt["cam_t_m2c"]), inst.translation * 1000, atol=1e-3)
            # objects stand on the table: the model in the world has its lowest point at z = 0
            verts, _ = load_ply(exported / "models" / f"obj_{gt['obj_id']:06d}.ply")
            m2c = np.eye(4)
            m2c[:3, :3] = np.array(gt["cam_R_m2c"]).reshape(3, 3)
            m2c[:3, 3] = gt["cam_t_m2c"]
            world = (np.linalg.inv(w2c) @ (m2c @ np.c_[verts, np.ones(len(verts))].T / [[1000], [1000], [1000], [1]]))
            assert abs(world[2].min()) < 0.01
            visib = read_mask(scene_dir / "mask_visib" / f"{f['im_id']:06d}_{gt_id:06d}.png")
            np.testing.assert_array_equal(visib, obs[v + "instance_mask"] == inst.instance_id)
            info = infos[gt_id]
            assert info["px_count_visib"] == inst.visible_pixels  # ground truth: the clean visible mask
            assert 0 <= info["visib_fract"] <= 1
            assert gt["handle_visible"] == inst.handle_visible
            assert f["instance_obj_ids"][gt_id] == gt["obj_id"] and f["instance_categories"][gt_id] == inst.category
    targets = load_json(exported / "test_targets_bop19.json")
    assert targets and {"im_id", "inst_count", "obj_id", "scene_id"} == set(targets[0])
    assert (exported / "priors" / "can.npy").is_file()


def test_bop_cli_errors(source, tmp_path):
    from simgen.cli import main

    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "x").write_text("")
    assert main(["export", "--format", "bop", str(source), str(tmp_path / "o")]) == 2  # OUT not empty
    assert main(["export", "--format", "bop", str(tmp_path / "nothing"), str(tmp_path / "p"), "--no-color"]) == 2
    assert main(["export", "--format", "bop", str(source), str(tmp_path / "q"), "--no-color", "--depth-scale", "0"]) == 2


def test_amodal_counts_include_what_falls_outside_the_image(source):
    """BOP's px_count_all and bbox_obj count the whole silhouette, the truncated part too:
    moving the principal point so that objects leave the image keeps the counts and shifts the box."""
    import dataclasses

    from simgen.dataset.export_common import SourceDataset, TruthRenderer

    src = SourceDataset(source)
    frame = next(src.frames())
    with TruthRenderer(src) as renderer:
        full = renderer.amodal_masks(frame)
        K = frame.obs.intrinsics.copy()
        K[0, 2] += src.width / 2  # everything moves half an image to the right
        shifted = renderer.amodal_masks(dataclasses.replace(frame, obs=dataclasses.replace(frame.obs, intrinsics=K)))
    cut = 0
    for i, a in full.items():
        b = shifted[i]
        assert a.pixel_count >= a.mask.sum() > 0
        assert abs(b.pixel_count - a.pixel_count) <= 0.01 * a.pixel_count + 2
        assert abs(b.bbox[0] - (a.bbox[0] + src.width // 2)) <= 1 and abs(b.bbox[2] - a.bbox[2]) <= 1
        cut += b.mask.sum() < b.pixel_count and a.mask.sum() == a.pixel_count
    assert cut >= 1  # at least one whole object now reaches outside the image
