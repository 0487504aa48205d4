"""End-to-end generation: determinism, physics sanity, depth correctness, the GT boundary."""

import json
import shutil

import numpy as np
import pytest
import trimesh

from conftest import tiny
from simgen.dataset import layout
from simgen.dataset.ground_truth_reader import GroundTruthReader
from simgen.dataset.manifest import file_sha256, read_manifest
from simgen.dataset.npz import read_npz
from simgen.dataset.observation_reader import ObservationReader
from simgen.generate import generate_dataset


def test_manifest_is_complete_and_checksums_match(clean_dataset):
    m = read_manifest(clean_dataset)
    assert m["status"] == "complete" and m["num_scenes"] == 6 and len(m["scenes"]) == 6
    for i in range(6):
        entry = m["scenes"][layout.scene_name(i)]
        assert entry["observation_sha256"] == file_sha256(layout.observation_path(clean_dataset, i))
        assert entry["ground_truth_sha256"] == file_sha256(layout.ground_truth_path(clean_dataset, i))
    assert m["seed"] == 11 and "pybullet" in m["software"] and m["recipe"]["name"] == "tabletop"


def test_same_seed_same_observations_whatever_the_workers(clean_dataset, tmp_path, cache_dir):
    recipe = tiny("tabletop")
    generate_dataset(recipe, tmp_path / "w2", num_scenes=6, seed=11, workers=2, cache_dir=cache_dir, progress=False)
    a, b = read_manifest(clean_dataset)["scenes"], read_manifest(tmp_path / "w2")["scenes"]
    assert a == b
    generate_dataset(recipe, tmp_path / "other", num_scenes=2, seed=12, workers=1, cache_dir=cache_dir, progress=False)
    c = read_manifest(tmp_path / "other")["scenes"]
    assert c["scene_000000"] != a["scene_000000"], "a different seed must give different scenes"


def test_physics_sanity_after_settling(clean_dataset):
    gt = GroundTruthReader(clean_dataset)
    for i in range(6):
        d = gt.scene_arrays(i)
        meshes = []
        for k, asset_id in enumerate(d["asset_ids"]):
            asset = gt.asset(str(asset_id))
            T = d["nocs_to_world"][k].astype(np.float64)
            v = np.asarray(asset.mesh.vertices) * d["scales"][k] @ T[:3, :3].T + T[:3, 3]
            # upright scatter: every object stands on the table top (z = 0), none floats or sinks
            assert -0.002 < v[:, 2].min() < 0.005, f"scene {i} object {k} lowest point {v[:, 2].min():.4f} m"
            up = T[:3, :3] @ np.array([0, 1.0, 0])
            assert up[2] > np.cos(np.radians(15)), f"scene {i} object {k} tipped over"
            meshes.append(trimesh.Trimesh(v, asset.mesh.faces, process=False))
        # no object's surface points lie deep inside another object
        rng = np.random.default_rng(i)
        for a in range(len(meshes)):
            pts, _ = trimesh.sample.sample_surface(meshes[a], 300, seed=int(rng.integers(1 << 30)))
            for b in range(len(meshes)):
                if a != b:
                    depth = trimesh.proximity.signed_distance(meshes[b], pts)
                    assert depth.max() < 0.003, f"scene {i}: objects {a} and {b} interpenetrate by {depth.max():.4f} m"


def test_clean_points_lie_on_the_posed_mesh(clean_dataset):
    """Back-projected observation points lie within 2 mm of the ground-truth mesh surface."""
    obs, gt = ObservationReader(clean_dataset), GroundTruthReader(clean_dataset)
    checked = 0
    for i in obs.indices:
        view = obs.scene(i).views[0]
        truth = {g.instance_id: g for g in gt.view(i, 0)}
        for k, inst in enumerate(view.instance_ids):
            g = truth[int(inst)]
            assert g.observed and g.category == str(view.categories[k])
            asset = gt.asset(g.asset_id)
            v = g.scale * np.asarray(asset.mesh.vertices) @ g.rotation.T.astype(np.float64) + g.translation
            mesh = trimesh.Trimesh(v, asset.mesh.faces, process=False)
            _, dist, _ = trimesh.proximity.closest_point(mesh, view.points[k].astype(np.float64))
            assert dist.max() < 0.002, f"scene {i} instance {inst}: point {dist.max() * 1000:.2f} mm off the surface"
            # normals face the camera
            assert np.all(np.einsum("ij,ij->i", view.normals[k], view.points[k]) <= 1e-6)
            checked += 1
    assert checked >= 6


def test_unobserved_instances_are_marked_in_ground_truth(clean_dataset):
    obs, gt = ObservationReader(clean_dataset), GroundTruthReader(clean_dataset)
    recipe = read_manifest(clean_dataset)["recipe"]
    min_px = recipe["observation"]["min_visible_pixels"]
    for i in obs.indices:
        observed = set(obs.scene(i).views[0].instance_ids.tolist())
        for g in gt.view(i, 0):
            assert g.observed == (g.instance_id in observed)
            if g.visible_pixels < min_px:
                assert not g.observed
            assert 0.0 <= g.visible_fraction <= 1.0 + 1e-6


FORBIDDEN = ("rotation", "translation", "pose", "scale", "size", "nocs", "asset", "param", "mesh", "symmetr", "handle", "fraction", "world")


def test_observations_carry_no_ground_truth(clean_dataset):
    for path in (clean_dataset / layout.OBSERVATIONS).glob("scene_*.npz"):
        keys = read_npz(path).keys()
        for key in keys:
            name = key.split("/")[-1]
            if name == "camera_to_world":  # calibration, allowed
                continue
            assert not any(f in name for f in FORBIDDEN), f"{path.name}: key {key!r} looks like ground truth"
    allowed = {"num_views", "depth", "intrinsics", "camera_to_world", "instance_mask", "instance_ids", "categories",
               "points", "normals", "visible_pixels", "bbox_2d", "rgb", "point_rgb"}  # colour: scenes/tabletop.yaml
    keys = {k.split("/")[-1] for k in read_npz(layout.observation_path(clean_dataset, 0))}
    assert keys <= allowed, f"unexpected observation keys {keys - allowed}"


def test_observation_reader_works_without_ground_truth(clean_dataset, tmp_path):
    copy = tmp_path / "obs_only"
    shutil.copytree(clean_dataset, copy)
    shutil.rmtree(copy / layout.GROUND_TRUTH)
    reader = ObservationReader(copy)
    assert len(reader) == 6
    for i in reader.indices:
        v = reader.scene(i).views[0]
        assert v.points.shape[1:] == (256, 3) and v.depth.shape == (240, 320)
    priors = reader.priors()
    assert set(priors) == set(reader.categories)
    assert all(p.shape == (512, 3) for p in priors.values())
    with pytest.raises(FileNotFoundError):
        GroundTruthReader(copy)


def test_priors_come_from_the_family_not_the_instances(clean_dataset, tmp_path, cache_dir):
    # Another seed draws other instances; the priors must not change with them.
    generate_dataset(tiny("single"), tmp_path / "s", num_scenes=1, seed=99, workers=1, cache_dir=cache_dir, progress=False)
    for category in ObservationReader(tmp_path / "s").categories:
        a = np.load(layout.prior_path(clean_dataset, category))
        b = np.load(layout.prior_path(tmp_path / "s", category))
        assert np.array_equal(a, b)
        lo, hi = a.min(0), a.max(0)
        assert np.linalg.norm(hi - lo) == pytest.approx(1.0, abs=0.03), "prior in the NOCS frame"


def test_several_views_per_scene(tmp_path, cache_dir):
    recipe = tiny("single", camera__views=3)
    generate_dataset(recipe, tmp_path / "mv", num_scenes=1, seed=4, workers=1, cache_dir=cache_dir, progress=False)
    views = ObservationReader(tmp_path / "mv").scene(0).views
    assert len(views) == 3
    poses = [v.camera_to_world for v in views]
    assert not np.allclose(poses[0], poses[1]), "each view draws its own camera pose"
    gt = GroundTruthReader(tmp_path / "mv")
    for v in range(3):
        (g,) = gt.view(0, v)
        # the same object seen from each camera: camera-frame poses agree with the world pose
        world = np.asarray(poses[v], np.float64) @ np.r_[np.c_[g.rotation, g.translation], [[0, 0, 0, 1]]]
        assert np.allclose(world, gt.scene_arrays(0)["nocs_to_world"][0], atol=1e-4)
