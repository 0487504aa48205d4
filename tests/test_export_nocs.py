"""`simgen export --format nocs`, checked by a reader written from NOCS's published code
(hughw19/NOCS_CVPR2019 dataset.py ``load_mask``/``process_data``/``load_depth``, utils.py
``backproject``/``align``/``load_mesh``), not from the exporter: files are opened with PIL,
pickle and plain text, and the poses are derived the way NOCS derives them (a similarity fit
from NOCS-map points to back-projected depth points).
"""

from __future__ import annotations

import json
import pickle
import shutil

import numpy as np
import pytest
from PIL import Image

from conftest import tiny

SYNSET = ["BG", "bottle", "bowl", "camera", "can", "laptop", "mug"]


_SOURCE: dict = {}


def export_source(tmp_path_factory, cache_dir):
    """One small dataset for the NOCS and BOP export tests of a session (2 scenes x 2 views, colour on)."""
    if "path" not in _SOURCE:
        from simgen.generate import generate_dataset

        out = tmp_path_factory.mktemp("export_src") / "data"
        generate_dataset(tiny("tabletop", camera__views=2, appearance__enabled=True), out, num_scenes=2, seed=5, workers=1,
                         cache_dir=cache_dir, progress=False)
        _SOURCE["path"] = out
    return _SOURCE["path"]


@pytest.fixture(scope="module")
def source(tmp_path_factory, cache_dir):
    return export_source(tmp_path_factory, cache_dir)


@pytest.fixture(scope="module")
def exported(source, tmp_path_factory):
    from simgen.dataset.export_nocs import export_nocs

    out = tmp_path_factory.mktemp("nocs_out") / "nocs"
    summary = export_nocs(source, out, progress=False)
    assert summary.frames == 4 and summary.color
    return out


# ---- a NOCS reader, from the published code ---------------------------------------------------


def read_mask(path):
    """dataset.py: ``cv2.imread(mask_path)[:, :, 2]`` (cv2 is BGR: the red channel)."""
    return np.array(Image.open(path).convert("RGB"))[:, :, 0].astype(np.int32)


def read_coord(path):
    """dataset.py: ``cv2.imread(coord_path)[:, :, :3][:, :, (2, 1, 0)] / 255``, then ``z = 1 - z``."""
    coord = np.array(Image.open(path).convert("RGB"), dtype=np.float32) / 255
    coord[:, :, 2] = 1 - coord[:, :, 2]
    return coord


def read_depth(path):
    depth = np.array(Image.open(path))
    assert depth.dtype == np.uint16 and depth.ndim == 2  # load_depth's "uint16" branch
    return depth


def read_meta(path):
    lines = open(path).read().splitlines()
    return [(int(w[0]), int(w[1]), w[2]) for w in (line.split(" ") for line in lines)]


def read_obj(path):
    """utils.load_mesh: 'v x y z' and 'f a b c' lines split on single spaces."""
    v, f = [], []
    for line in open(path):
        w = line.strip().split(" ")
        if w[0] == "v":
            v.append([float(x) for x in w[1:4]])
        elif w[0] == "f":
            f.append([int(x.split("/")[0]) - 1 for x in w[1:4]])
    return np.array(v), np.array(f)


def backproject_opencv(depth_mm, K, mask):
    """Camera-frame points (metres, OpenCV axes) of the mask's pixels with depth (NOCS's
    ``backproject`` gives -x, -y of these; its ``align`` multiplies by diag(-1, -1, 1) back)."""
    rows, cols = np.nonzero(mask & (depth_mm > 0))
    z = depth_mm[rows, cols] / 1000.0
    return np.stack([(cols - K[0, 2]) * z / K[0, 0], (rows - K[1, 2]) * z / K[1, 1], z], 1), rows, cols


def umeyama(src, dst):
    """Similarity (s, R, t) minimising |dst - (s R src + t)|^2 (Umeyama 1991)."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    U, D, Vt = np.linalg.svd(b.T @ a / len(src))
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    s = np.trace(np.diag(D) @ S) / a.var(0).sum()
    return s, R, mu_d - s * R @ mu_s


def frames(out):
    side = json.loads((out / "simgen_export.json").read_text())
    return side, side["frames"]


# ---- tests ----------------------------------------------------------------------------------


def test_nocs_map_and_depth_recover_the_ground_truth_poses(exported):
    """NOCS derives poses by fitting the NOCS map to the depth: that fit must give gt_RTs."""
    side, fr = frames(exported)
    fitted = 0
    for f in fr:
        stem = exported / f["path"]
        mask, coord, depth = read_mask(f"{stem}_mask.png"), read_coord(f"{stem}_coord.png"), read_depth(f"{stem}_depth.png")
        meta = {i: (c, name) for i, c, name in read_meta(f"{stem}_meta.txt")}
        scene_dir = f["path"].split("/")[-2]
        gt = pickle.load(open(exported / f"gts/real_test/results_real_test_{scene_dir}_{f['path'][-4:]}.pkl", "rb"))
        # process_data: the ids in the mask (255 = background) that meta lists with a class
        ids = [i for i in sorted(np.unique(mask)) if i != 255 and meta.get(i, (0,))[0] != 0]
        assert list(gt["gt_class_ids"]) == [meta[i][0] for i in ids]
        assert len(gt["gt_RTs"]) == len(gt["gt_scales"]) == len(gt["gt_handle_visibility"]) == len(ids)
        K = np.array(f["intrinsics"])
        for k, i in enumerate(ids):
            inst = mask == i
            pts, rows, cols = backproject_opencv(depth, K, inst)
            nocs = coord[rows, cols] - 0.5
            assert (coord[inst].sum(-1) > 0).mean() > 0.99  # the NOCS map covers the (clean) mask
            if len(pts) < 300:
                continue
            s, R, t = umeyama(nocs, pts)
            RT = gt["gt_RTs"][k]
            s_gt = np.cbrt(np.linalg.det(RT[:3, :3]))
            R_gt = RT[:3, :3] / s_gt
            # the map is of the model's own surface, so even symmetric shapes give their full rotation;
            # half a pixel of misregistration between map and depth would move t by more than 1 mm
            assert abs(s / s_gt - 1) < 0.005, (f, i, s, s_gt)
            angle = np.degrees(np.arccos(np.clip((np.trace(R @ R_gt.T) - 1) / 2, -1, 1)))
            assert angle < 0.5, (f, i, angle)
            assert np.linalg.norm(t - RT[:3, 3]) < 0.001, (f, i, t, RT[:3, 3])
            # and the fitted similarity puts the NOCS points on the depth points
            assert np.median(np.linalg.norm(nocs @ (s * R).T + t - pts, axis=1)) < 0.002
            fitted += 1
    assert fitted >= 4


def test_nocs_ground_truth_matches_the_native_dataset(exported, source):
    """Pickles, meta and models mean what the native ground truth says (NOCS conventions)."""
    from simgen.dataset.ground_truth_reader import GroundTruthReader
    from simgen.dataset.npz import read_npz

    truth = GroundTruthReader(source)
    side, fr = frames(exported)
    assert side["format"] == "nocs" and side["depth_unit_mm"] == 1.0 and side["color"] is True
    assert side["seed"] == 5 and side["points_per_instance"] == 256 and side["min_visible_pixels"] == 40
    assert sorted((f["scene"], f["view"]) for f in fr) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    for f in fr:
        stem = exported / f["path"]
        assert f["path"] == f"real/test/scene_{f['scene']}/{f['view']:04d}"
        obs = read_npz(source / "observations" / f"scene_{f['scene']:06d}.npz")
        v = f"view_{f['view']}/"
        np.testing.assert_allclose(f["intrinsics"], obs[v + "intrinsics"], atol=1e-4)
        # depth: uint16 mm of the observed depth; mask: the observed ids, 255 off objects
        np.testing.assert_allclose(read_depth(f"{stem}_depth.png") / 1000.0, obs[v + "depth"], atol=0.0005 + 1e-6)
        mask = read_mask(f"{stem}_mask.png")
        np.testing.assert_array_equal(np.where(mask == 255, 0, mask), obs[v + "instance_mask"])
        np.testing.assert_array_equal(np.array(Image.open(f"{stem}_color.png")), obs[v + "rgb"])  # RGB, as cv2 ::-1
        insts = {t.instance_id: t for t in truth.view(f["scene"], f["view"])}
        meta = read_meta(f"{stem}_meta.txt")
        assert [i for i, _, _ in meta] == sorted(insts)  # every placed instance, ids 1..M
        for i, c, name in meta:
            assert SYNSET[c] == insts[i].category and name == insts[i].asset_id
        gt = pickle.load(open(exported / f"gts/real_test/results_real_test_scene_{f['scene']}_{f['view']:04d}.pkl", "rb"))
        assert gt["image_path"] == f["path"]
        ids = [i for i in sorted(np.unique(mask)) if i != 255]
        for k, i in enumerate(ids):
            t = insts[i]
            np.testing.assert_allclose(gt["gt_RTs"][k][:3, :3], t.scale * t.rotation, atol=1e-5)
            np.testing.assert_allclose(gt["gt_RTs"][k][:3, 3], t.translation, atol=1e-6)
            np.testing.assert_array_equal(gt["gt_RTs"][k][3], [0, 0, 0, 1])
            np.testing.assert_allclose(gt["gt_scales"][k], t.size, atol=1e-6)
            assert gt["gt_handle_visibility"][k] == (0 if t.category == "mug" and not t.handle_visible else 1)
            rows, cols = np.nonzero(mask == i)  # extract_bboxes: y1, x1, y2, x2 with exclusive ends
            np.testing.assert_array_equal(gt["gt_bboxes"][k], [rows.min(), cols.min(), rows.max() + 1, cols.max() + 1])
            # models: process_data reads <name>.txt and normalises it; load_mesh(is_normalized) scales
            # the obj to a unit diagonal; the model in the pose lands on the depth
            model_dir = exported / "obj_models" / "real_test"
            extents = np.loadtxt(model_dir / f"{t.asset_id}.txt")
            np.testing.assert_allclose(extents / np.linalg.norm(extents), gt["gt_scales"][k], atol=1e-5)
            verts, faces = read_obj(model_dir / f"{t.asset_id}.obj")
            diffs = verts.max(0) - verts.min(0)
            np.testing.assert_allclose(diffs, extents, atol=1e-5)
            np.testing.assert_allclose(np.linalg.norm(diffs), t.scale, rtol=1e-4)  # metric model: s = diagonal
            np.testing.assert_allclose((verts.max(0) + verts.min(0)) / 2, 0, atol=1e-5)  # bbox centre at origin
    for c in ("bottle", "mug"):
        np.testing.assert_array_equal(np.load(exported / "priors" / f"{c}.npy"), np.load(source / "priors" / f"{c}.npy"))


def test_nocs_export_refuses_what_it_cannot_do(source, tmp_path):
    from simgen.cli import main
    from simgen.dataset.export_common import ExportError
    from simgen.dataset.export_nocs import export_nocs
    from simgen.dataset.npz import read_npz, write_npz

    # a dataset without colour: stop and name the recipe setting, or leave colour out with --no-color
    grey = tmp_path / "grey"
    shutil.copytree(source, grey)
    for path in (grey / "observations").glob("*.npz"):
        write_npz(path, {k: a for k, a in read_npz(path).items() if not k.endswith("rgb")})
    with pytest.raises(ExportError, match="appearance.enabled.*--no-color"):
        export_nocs(grey, tmp_path / "a", progress=False)
    assert not (tmp_path / "a").exists() or not any((tmp_path / "a").iterdir())
    summary = export_nocs(grey, tmp_path / "a", no_color=True, progress=False)
    assert not summary.color and summary.frames == 4
    assert not list((tmp_path / "a").rglob("*_color.png")) and list((tmp_path / "a").rglob("*_coord.png"))
    assert json.loads((tmp_path / "a" / "simgen_export.json").read_text())["color"] is False

    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "x.txt").write_text("keep me")
    with pytest.raises(ExportError, match="not empty"):
        export_nocs(source, busy, progress=False)
    assert (busy / "x.txt").read_text() == "keep me" and len(list(busy.iterdir())) == 1
    assert main(["export", "--format", "nocs", str(source), str(busy)]) == 2
    with pytest.raises(ExportError, match="split"):
        export_nocs(source, tmp_path / "b", split="val")
