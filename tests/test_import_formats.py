"""Importers of the NOCS and BOP layouts, on small folders written here by hand from the public
specifications (hughw19/NOCS_CVPR2019 dataset.py / utils.py; thodan/bop_toolkit
docs/bop_datasets_format.md, inout.py), independent of simgen's exporter."""

from __future__ import annotations

import ast
import json
import os
import pickle
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from simgen.camera import REAL275_CX, REAL275_CY, REAL275_FX, REAL275_FY
from simgen.dataset.formats import detect_format, open_observations
from simgen.dataset.formats_truth import open_ground_truth
from simgen.dataset.import_common import ImportedDatasetWarning, estimate_camera_to_world
from simgen.observations import extract_instances
from simgen.pipeline import view_rngs

REPO = Path(__file__).resolve().parents[1]
H, W = 480, 640
REAL_K = np.array([[REAL275_FX, 0, REAL275_CX], [0, REAL275_FY, REAL275_CY], [0, 0, 1]], np.float32)
#: The world's up axis in the camera frame of the hand-made views (camera looking down at the table).
UP = np.array([0.0, -0.8, -0.6])
HEIGHT = 0.5  # m, camera above the table


def table_depth(K: np.ndarray) -> np.ndarray:
    """(H, W) float64 z-depth of the table plane up . p = -HEIGHT (no return beyond 3 m)."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    t = -HEIGHT / (rays @ UP)
    return np.where((t > 0) & (t < 3.0), t, 0.0)


#: instance id -> (NOCS class id, (row0, row1, col0, col1) of its box in the mask)
INSTANCES = {1: (1, (250, 310, 200, 240)), 2: (6, (260, 290, 400, 430)), 3: (0, (300, 320, 500, 520)),
             4: (4, (380, 390, 100, 110))}  # 3: a distractor (class 0); 4: 100 px, under min_visible_pixels
MODELS = {1: "bottle_red_stanford_norm", 2: "mug_brown_starbucks_norm", 3: "distractor", 4: "can_arizona_tea_norm"}


def frame_images(shift: int):
    """(depth mm uint16, mask ids int32 with 0 background) of one hand-made frame."""
    depth = table_depth(REAL_K)
    mask = np.zeros((H, W), np.int32)
    for iid, (_, (r0, r1, c0, c1)) in INSTANCES.items():
        mask[r0:r1, c0 + shift:c1 + shift] = iid
        depth[r0:r1, c0 + shift:c1 + shift] -= 0.05  # the object's front, 5 cm above the table
    depth[255, 205 + shift] = 0  # one dropout inside the bottle
    return np.round(depth * 1000).astype(np.uint16), mask


def rt(angle: float, t, s: float) -> np.ndarray:
    c, n = np.cos(angle), np.sin(angle)
    T = np.eye(4)
    T[:3, :3] = s * np.array([[c, 0, n], [0, 1, 0], [-n, 0, c]])
    T[:3, 3] = t
    return T


GT = {1: (rt(0.3, [0.0, 0.1, 0.6], 0.21), [0.35, 0.93, 0.35]),
      2: (rt(-1.0, [0.1, 0.1, 0.62], 0.14), [0.7, 0.5, 0.5]),
      4: (rt(0.5, [-0.2, 0.2, 0.65], 0.15), [0.46, 0.77, 0.46])}


def write_nocs(root: Path, frames=(("scene_1", 0), ("scene_1", 1), ("scene_2", 0))) -> Path:
    """A REAL275-like tree: real_test/scene_<n>/, gts/real_test/ pickles, obj_models/real_test/."""
    for folder, frame in frames:
        d = root / "real_test" / folder
        d.mkdir(parents=True, exist_ok=True)
        depth_mm, mask = frame_images(shift=5 * frame)
        Image.fromarray(depth_mm).save(d / f"{frame:04d}_depth.png")
        encoded = np.where(mask == 0, 255, mask).astype(np.uint8)
        # what NOCS reads: cv2 BGR channel 2 (red); the other channels hold something else on purpose
        Image.fromarray(np.stack([encoded, np.full_like(encoded, 7), np.zeros_like(encoded)], -1)).save(
            d / f"{frame:04d}_mask.png")
        (d / f"{frame:04d}_meta.txt").write_text(
            "".join(f"{i} {c} {MODELS[i]}\n" for i, (c, _) in INSTANCES.items()))
        g = root / "gts" / "real_test"
        g.mkdir(parents=True, exist_ok=True)
        ids = [1, 2, 4]  # process_data's order: class > 0, present in the mask, increasing id
        with open(g / f"results_real_test_{folder}_{frame:04d}.pkl", "wb") as f:
            pickle.dump({"image_path": f"data/real/test/{folder}/{frame:04d}",
                         "gt_class_ids": np.array([INSTANCES[i][0] for i in ids], np.int32),
                         "gt_RTs": np.stack([GT[i][0] for i in ids]).astype(np.float32),
                         "gt_scales": np.array([GT[i][1] for i in ids], np.float32),
                         "gt_handle_visibility": np.array([1, 0, 1], np.float32),
                         "gt_bboxes": np.zeros((3, 4), np.int32)}, f, protocol=2)
    models = root / "obj_models" / "real_test"
    models.mkdir(parents=True, exist_ok=True)
    for i, (_, extents) in GT.items():  # boxes in metres, off-centre: the reader re-centres them
        box = trimesh.creation.box(extents=np.array(extents) * 0.2)
        box.apply_translation([0.3, -0.1, 0.05])
        box.export(models / f"{MODELS[i]}.obj")
    return root


@pytest.fixture(scope="module")
def nocs_root(tmp_path_factory) -> Path:
    return write_nocs(tmp_path_factory.mktemp("nocs") / "NOCS")


def test_detects_each_layout(nocs_root, tmp_path):
    assert detect_format(nocs_root) == "nocs"
    assert detect_format(nocs_root / "real_test") == "nocs"
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no known dataset layout"):
        detect_format(tmp_path / "empty")
    with pytest.raises(FileNotFoundError):
        detect_format(tmp_path / "absent")


def test_nocs_observations_follow_the_published_layout(nocs_root):
    with pytest.warns(ImportedDatasetWarning):
        reader = open_observations(nocs_root)
        scene = reader.scene(1)
    assert len(reader) == 3 and reader.indices == [0, 1, 2]  # without sidecar: one scene per frame
    assert set(reader.categories) == {"bottle", "bowl", "camera", "can", "laptop", "mug"}
    view = scene.views[0]
    np.testing.assert_allclose(view.intrinsics, REAL_K)
    depth_mm, mask = frame_images(shift=5)  # scene 1 = scene_1/0001
    np.testing.assert_array_equal(view.depth, depth_mm.astype(np.float32) / np.float32(1000))
    np.testing.assert_array_equal(view.instance_mask, mask)  # 255 -> 0, the red channel only
    # the distractor (class 0) and the 100-pixel can are not cut out
    assert view.instance_ids.tolist() == [1, 2] and view.categories.tolist() == ["bottle", "mug"]
    assert view.visible_pixels.tolist() == [60 * 40 - 1, 30 * 30]  # the dropout does not count
    assert view.bbox_2d.tolist() == [[205, 250, 244, 309], [405, 260, 434, 289]]
    # the points: the pipeline's cut with the points stream view_rngs(0, 1, 0)[1]
    expected = extract_instances(view.depth, mask, REAL_K, {1: "bottle", 2: "mug", 4: "can"}, 1024, 150,
                                 view_rngs(0, 1, 0)[1])
    np.testing.assert_array_equal(view.points, np.stack([e.points for e in expected]))
    np.testing.assert_allclose(view.normals, np.stack([e.normals for e in expected]), atol=1e-6)
    assert view.points.shape == (2, 1024, 3)
    u = np.rint(view.points[0, :, 0] / view.points[0, :, 2] * REAL275_FX + REAL275_CX)
    assert u.min() >= 205 and u.max() < 245  # every bottle point is a bottle pixel
    # extrinsics estimated from the table plane: the world's up axis within a degree
    up = view.camera_to_world[2, :3]
    assert np.degrees(np.arccos(np.clip(up @ UP / np.linalg.norm(UP), -1, 1))) < 1.0
    # another seed, another draw of the same pixels
    with pytest.warns(ImportedDatasetWarning):
        other = open_observations(nocs_root, seed=5).scene(1).views[0]
    assert other.visible_pixels.tolist() == view.visible_pixels.tolist()
    assert not np.array_equal(other.points, view.points)


def test_nocs_ground_truth_reads_the_evaluation_pickles(nocs_root):
    truth = open_ground_truth(nocs_root)
    gts = truth.view(0, 0)
    assert [g.instance_id for g in gts] == [1, 2, 4]
    assert [g.category for g in gts] == ["bottle", "mug", "can"]
    assert [g.observed for g in gts] == [True, True, False]
    for g in gts:
        T, extents = GT[g.instance_id]
        np.testing.assert_allclose(g.nocs_to_camera, T, atol=1e-5)
        np.testing.assert_allclose(g.size, extents, atol=1e-6)
    mug = gts[1]
    assert mug.asset_id == MODELS[2] and not mug.handle_visible and mug.symmetric_about_y
    assert gts[0].symmetric_about_y and gts[0].visible_pixels == 60 * 40
    shape = truth.asset(MODELS[1]).dense_points
    assert shape.shape == (4096, 3)
    lo, hi = shape.min(0), shape.max(0)
    np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-6)  # the NOCS frame: centred,
    assert np.linalg.norm(hi - lo) == pytest.approx(1.0, abs=1e-6)  # unit diagonal
    np.testing.assert_allclose(truth.asset(MODELS[1]).size, np.array(GT[1][1]) / np.linalg.norm(GT[1][1]), atol=1e-6)
    np.testing.assert_array_equal(truth.asset(MODELS[1]).dense_points, shape)


def test_nocs_pickles_are_decoded_without_running_code(nocs_root, tmp_path):
    import shutil

    root = tmp_path / "evil"
    shutil.copytree(nocs_root, root)

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned > " + str(tmp_path / "pwned"),))

    with open(root / "gts" / "real_test" / "results_real_test_scene_1_0000.pkl", "wb") as f:
        pickle.dump({"gt_class_ids": Evil(), "gt_RTs": 0, "gt_scales": 0}, f)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ImportedDatasetWarning)
        truth = open_ground_truth(root)
        with pytest.raises(ValueError, match="refusing to load"):
            truth.view(0, 0)
    assert not (tmp_path / "pwned").exists()


def test_oracle_scores_perfect_on_an_imported_nocs_dataset(nocs_root, tmp_path):
    from selfsrpe.cli import main

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ImportedDatasetWarning)
        assert main(["evaluate", "--data", str(nocs_root), "--format", "nocs", "--estimator", "oracle",
                     "--out", str(tmp_path / "report"), "--overlays", "1"]) == 0
    metrics = json.loads((tmp_path / "report" / "metrics.json").read_text())
    assert metrics["dataset_format"] == "nocs" and metrics["scenes"] == 3 and metrics["objects"] == 6
    for key in ("iou50", "iou75", "5deg2cm"):
        assert metrics["mean"][key] == pytest.approx(100.0)  # percent


def test_camera25_layout_folders_meta_depth_encoding_and_models(tmp_path):
    """CAMERA25 as published: val/NNNNN/ folders, four-word meta lines (synset, model id), the
    3-channel depth encoding of dataset.py (BGR[1] * 256 + BGR[2]), results_val_* pickles and
    ShapeNet models under obj_models/val/<synset>/<id>/model.obj (z flipped, as NOCS loads them)."""
    d = tmp_path / "CAMERA" / "val" / "00007"
    d.mkdir(parents=True)
    depth_mm, mask = frame_images(shift=0)
    Image.fromarray(np.stack([(depth_mm % 256).astype(np.uint8), (depth_mm // 256).astype(np.uint8),
                              np.zeros_like(depth_mm, np.uint8)], -1)).save(d / "0002_depth.png")  # RGB: R low, G high
    Image.fromarray(np.where(mask == 0, 255, mask).astype(np.uint8)).save(d / "0002_mask.png")  # greyscale
    (d / "0002_meta.txt").write_text("".join(f"{i} {c} 0{c}000000 model{i}\n" for i, (c, _) in INSTANCES.items()))
    (tmp_path / "CAMERA" / "gts" / "val").mkdir(parents=True)
    with open(tmp_path / "CAMERA" / "gts" / "val" / "results_val_00007_0002.pkl", "wb") as f:
        pickle.dump({"gt_class_ids": np.array([1, 6, 4]), "gt_RTs": np.stack([GT[i][0] for i in (1, 2, 4)]),
                     "gt_scales": np.array([GT[i][1] for i in (1, 2, 4)]), "gt_handle_visibility": np.ones(3)}, f)
    model = tmp_path / "CAMERA" / "obj_models" / "val" / "01000000" / "model1" / "model.obj"
    model.parent.mkdir(parents=True)
    wedge = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 3]], [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    wedge.export(model)
    reader = open_observations(tmp_path / "CAMERA")
    with pytest.warns(ImportedDatasetWarning):
        view = reader.scene(0).views[0]
    np.testing.assert_allclose(view.intrinsics, [[577.5, 0, 319.5], [0, 577.5, 239.5], [0, 0, 1]])
    np.testing.assert_array_equal(view.depth, depth_mm.astype(np.float32) / np.float32(1000))
    assert view.instance_ids.tolist() == [1, 2] and view.categories.tolist() == ["bottle", "mug"]
    truth = open_ground_truth(tmp_path / "CAMERA")
    gts = truth.view(0, 0)
    assert [g.asset_id for g in gts] == ["01000000/model1", "06000000/model2", "04000000/model4"]
    shape = truth.asset("01000000/model1").dense_points
    top = 1.5 / np.sqrt(14)  # centred: z in [-top, top]; flipped, the base face (z = 0) is at +top, the apex at -top
    assert np.mean(shape[:, 2] > top - 1e-4) > 0.05 and np.mean(shape[:, 2] < -top + 1e-2) < 0.01
    np.testing.assert_allclose(truth.asset("01000000/model1").size, np.array([1, 2, 3]) / np.sqrt(14), atol=1e-6)


def test_plane_extrinsics_need_a_plane():
    rng = np.random.default_rng(0)
    assert np.isnan(estimate_camera_to_world(np.zeros((H, W), np.float32), np.zeros((H, W), np.int32),
                                             REAL_K, rng)).all()


# ---- BOP ----------------------------------------------------------------------------------

BOP_K = np.array([[300.0, 0, 160.0], [0, 300.0, 120.0], [0, 0, 1]])
#: annotation k -> (obj_id, (row0, row1, col0, col1)); obj 1 a bottle, 2 a mug
BOP_ANNOTATIONS = [(2, (100, 140, 60, 100)), (1, (90, 170, 200, 240))]
BOP_EXTENTS_MM = {1: (60.0, 180.0, 60.0), 2: (110.0, 90.0, 85.0)}


def write_bop(root: Path, sidecar: dict | None) -> Path:
    """A BOP scenewise folder: test/000003 with images 0 (extrinsics given) and 1 (none)."""
    scene = root / "test" / "000003"
    (scene / "depth").mkdir(parents=True)
    (scene / "mask_visib").mkdir()
    w2c = np.eye(4)
    w2c[:3, :3] = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]) @ np.array(  # camera 30 deg down
        [[1, 0, 0], [0, np.cos(0.5), -np.sin(0.5)], [0, np.sin(0.5), np.cos(0.5)]])
    w2c[:3, 3] = [0.0, 0.1, 0.8]
    cameras, gts = {}, {}
    for im in (0, 1):
        depth = np.full((240, 320), 0.9)
        for k, (_, (r0, r1, c0, c1)) in enumerate(BOP_ANNOTATIONS):
            depth[r0:r1, c0 + im:c1 + im] = 0.7
            mask = np.zeros((240, 320), np.uint8)
            mask[r0:r1, c0 + im:c1 + im] = 255
            Image.fromarray(mask).save(scene / "mask_visib" / f"{im:06d}_{k:06d}.png")
        Image.fromarray(np.round(depth * 1000 / 0.1).astype(np.uint16)).save(scene / "depth" / f"{im:06d}.png")
        cameras[str(im)] = {"cam_K": BOP_K.ravel().tolist(), "depth_scale": 0.1}
        if im == 0:
            cameras[str(im)].update(cam_R_w2c=w2c[:3, :3].ravel().tolist(), cam_t_w2c=(w2c[:3, 3] * 1000).tolist())
        gts[str(im)] = [{"obj_id": o, "cam_R_m2c": rt(0.2 * (k + 1), [0, 0, 0], 1.0)[:3, :3].ravel().tolist(),
                         "cam_t_m2c": [10.0 * k, -20.0, 700.0 + im]} for k, (o, _) in enumerate(BOP_ANNOTATIONS)]
    (scene / "scene_camera.json").write_text(json.dumps(cameras))
    (scene / "scene_gt.json").write_text(json.dumps(gts))
    models = root / "models"
    models.mkdir()
    info = {}
    for obj, extents in BOP_EXTENTS_MM.items():
        trimesh.creation.box(extents=extents).export(models / f"obj_{obj:06d}.ply")
        info[str(obj)] = {"diameter": float(np.linalg.norm(extents)), **{f"min_{a}": -e / 2 for a, e in zip("xyz", extents)},
                          **{f"size_{a}": e for a, e in zip("xyz", extents)}}
    (models / "models_info.json").write_text(json.dumps(info))
    if sidecar is not None:
        (root / "simgen_export.json").write_text(json.dumps(sidecar))
    return root


@pytest.fixture(scope="module")
def bop_root(tmp_path_factory) -> Path:
    return write_bop(tmp_path_factory.mktemp("bop") / "BOP", {"obj_categories": {"1": "bottle", "2": "mug"}})


def test_bop_observations_follow_the_scenewise_layout(bop_root, tmp_path):
    assert detect_format(bop_root) == "bop"
    reader = open_observations(bop_root)
    assert reader.indices == [3] and reader.categories == ("bottle", "mug")  # scene folder 000003, images = views
    with pytest.warns(ImportedDatasetWarning, match="estimated from the table plane|procedural"):
        scene = reader.scene(3)
        reader.prior("mug")
    a, b = scene.views
    np.testing.assert_allclose(a.intrinsics, BOP_K)
    np.testing.assert_allclose(a.depth[100, 60], 0.7, atol=1e-6)  # depth * depth_scale = mm
    assert a.instance_ids.tolist() == [1, 2] and a.categories.tolist() == ["mug", "bottle"]  # annotation k -> id k + 1
    assert a.visible_pixels.tolist() == [40 * 40, 80 * 40]
    mask = np.zeros((240, 320), np.int32)
    for k, (_, (r0, r1, c0, c1)) in enumerate(BOP_ANNOTATIONS):
        mask[r0:r1, c0 + 1:c1 + 1] = k + 1
    np.testing.assert_array_equal(b.instance_mask, mask)
    expected = extract_instances(b.depth, mask, BOP_K.astype(np.float32), {1: "mug", 2: "bottle"}, 1024, 150,
                                 view_rngs(0, 3, 1)[1])
    np.testing.assert_array_equal(b.points, np.stack([e.points for e in expected]))
    w2c = np.linalg.inv(a.camera_to_world)  # image 0: cam_R_w2c / cam_t_w2c (mm)
    np.testing.assert_allclose(w2c[:3, 3], [0.0, 0.1, 0.8], atol=1e-6)
    # image 1: none given, so the dominant plane (here the frontal background at 0.9 m) is the table
    np.testing.assert_allclose(b.camera_to_world[2, :3], [0, 0, -1], atol=1e-6)
    # a BOP folder of one's own needs the categories of its objects
    plain = write_bop(tmp_path / "plain", None)
    with pytest.raises(ValueError, match="obj_categories"):
        open_observations(plain).scene(0)  # without sidecar: one scene per image


def test_bop_ground_truth_reads_scene_gt_and_models(bop_root):
    truth = open_ground_truth(bop_root)
    gts = truth.view(3, 1)
    assert [(g.instance_id, g.category, g.asset_id) for g in gts] == [(1, "mug", "obj_000002"), (2, "bottle", "obj_000001")]
    for k, g in enumerate(gts):
        extents = np.array(BOP_EXTENTS_MM[BOP_ANNOTATIONS[k][0]])
        assert g.scale == pytest.approx(np.linalg.norm(extents) / 1000)
        np.testing.assert_allclose(g.size, extents / np.linalg.norm(extents), atol=1e-6)
        np.testing.assert_allclose(g.rotation, rt(0.2 * (k + 1), [0, 0, 0], 1.0)[:3, :3], atol=1e-6)
        np.testing.assert_allclose(g.translation, [0.01 * k, -0.02, 0.701], atol=1e-6)
        assert g.observed
    assert gts[0].handle_visible and not gts[0].symmetric_about_y  # no flag in BOP: NOCS's default
    assert gts[1].symmetric_about_y
    shape = truth.asset("obj_000001").dense_points
    assert np.linalg.norm(shape.max(0) - shape.min(0)) == pytest.approx(1.0, abs=1e-6)


# ---- the self-supervision boundary ---------------------------------------------------------

OBSERVATION_SIDE = ("formats", "import_common", "import_nocs", "import_bop")


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            out |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
    return out


def _reach(start: Path) -> set[str]:
    seen, stack = set(), [start]
    while stack:
        for name in _imports(stack.pop()):
            if not name.startswith("simgen"):
                continue
            seen.add(name)
            for candidate in (REPO / (name.replace(".", "/") + ".py"), REPO / name.replace(".", "/") / "__init__.py"):
                if candidate.is_file() and candidate not in seen:
                    seen.add(candidate)
                    stack.append(candidate)
    return {n for n in seen if isinstance(n, str)}


@pytest.mark.parametrize("module", OBSERVATION_SIDE)
def test_observation_side_never_reaches_ground_truth(module):
    reached = _reach(REPO / "simgen" / "dataset" / f"{module}.py")
    bad = sorted(n for n in reached if n.endswith("_truth") or "_truth." in n or "ground_truth_reader" in n)
    assert not bad, f"{module} reaches {bad}"
    assert "pickle" not in _imports(REPO / "simgen" / "dataset" / f"{module}.py")
    tree = ast.parse((REPO / "simgen" / "dataset" / f"{module}.py").read_text())
    docstrings = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Expr)}
    strings = [n.value for n in ast.walk(tree)
               if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docstrings]
    for word in (".pkl", "gts", "models_info", "cam_R_m2c", "cam_t_m2c", "obj_models", ".ply", ".obj"):
        assert not [x for x in strings if word in x], f"{module}.py names {word!r} in its code"
