"""IcpEstimator recovers known similarity transforms of prior-shaped partial views.

The views are rendered by ray casting the category's mean-shape mesh (the shape the prior is
sampled from) with the REAL275 camera, so the cloud is a true single-view partial surface.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial.transform import Rotation

from selfsrpe.estimators.base import InstanceEstimate
from selfsrpe.estimators.icp import IcpConfig, IcpEstimator, up_in_camera
from selfsrpe.registration.visibility import DepthContext
from simgen import Y_SYMMETRIC_CATEGORIES
from simgen.assets.families import FAMILIES, make_procedural_asset
from simgen.assets.library import category_prior
from simgen.camera import Intrinsics
from simgen.dataset.observation_reader import SceneObservation, ViewObservation
from simgen.transforms import look_at

K = Intrinsics().matrix.astype(np.float64)
WIDTH, HEIGHT = Intrinsics().width, Intrinsics().height


@lru_cache(maxsize=None)
def mean_asset(category: str):
    return make_procedural_asset(category, FAMILIES[category].mean_params(), f"{category}-mean")


@lru_cache(maxsize=None)
def prior(category: str) -> np.ndarray:
    return category_prior(category, 2048)


def fresh_rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


@pytest.fixture(scope="module")
def estimator():
    return IcpEstimator(seed=0)


def render(category: str, R: np.ndarray, t: np.ndarray, s: float, num_points: int = 1024, seed: int = 0):
    """Ray-cast the posed mean mesh; returns points, normals (N, 3), depth, mask and handle pixels."""
    asset = mean_asset(category)
    V = (s * np.asarray(asset.mesh.vertices) @ R.T + t).astype(np.float32)
    F = np.asarray(asset.mesh.faces, dtype=np.uint32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V), o3d.core.Tensor(F))
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float32)
    dirs = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    rays = np.concatenate([np.zeros_like(dirs), dirs], -1).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    t_hit = hit["t_hit"].numpy()
    mask = np.isfinite(t_hit)
    depth = np.where(mask, t_hit, 0.0).astype(np.float32)  # z-depth: the rays have unit z
    rows, cols = np.nonzero(mask)
    points = dirs[rows, cols] * depth[rows, cols, None]
    normals = hit["primitive_normals"].numpy()[rows, cols]
    normals[(normals * points).sum(1) > 0] *= -1.0
    prim = hit["primitive_ids"].numpy()[rows, cols]
    handle_pixels = int((asset.part_labels[prim] == 1).sum())
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(points), num_points, replace=len(points) < num_points)
    return points[pick].astype(np.float32), normals[pick].astype(np.float32), depth, mask, handle_pixels


def table_pose(elevation_deg: float, azimuth_deg: float, yaw_deg: float, tilt_deg: float = 0.0,
               distance: float = 0.8, offset=(0.03, -0.02)):
    """R, t of an object (NOCS y up, tilted a little) seen by a camera looking down at a table."""
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    eye = distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    aim = np.array([offset[0], offset[1], 0.0])
    cam_to_world = look_at(eye + aim, aim)
    nocs_to_world = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # NOCS y -> world z
    tilt = Rotation.from_rotvec(np.radians(tilt_deg) * np.array([1.0, 0.0, 0.0])).as_matrix()
    R_obj = nocs_to_world @ tilt @ Rotation.from_euler("y", yaw_deg, degrees=True).as_matrix()
    R = cam_to_world[:3, :3].T @ R_obj
    t = cam_to_world[:3, :3].T @ (np.array([offset[0], offset[1], 0.0]) - cam_to_world[:3, 3])
    return R, t


def errors(est: InstanceEstimate, R, t, s, symmetric: bool):
    if symmetric:
        rot = np.degrees(np.arccos(np.clip(est.rotation[:, 1] @ R[:, 1], -1, 1)))
    else:
        rot = np.degrees(np.arccos(np.clip((np.trace(est.rotation.T @ R) - 1) / 2, -1, 1)))
    return rot, 100 * np.linalg.norm(est.translation - t), abs(est.scale - s) / s


CASES = [
    # category, scale (bbox diagonal, m), elevation, azimuth, yaw, tilt (degrees)
    ("bottle", 0.26, 45.0, 20.0, 0.0, 12.0),
    ("bowl", 0.20, 55.0, 140.0, 0.0, -8.0),
    ("mug", 0.15, 40.0, 60.0, 17.0, 5.0),
    ("camera", 0.17, 35.0, 250.0, 33.0, 7.0),
    ("laptop", 0.42, 50.0, -60.0, 23.0, 4.0),
]


@pytest.mark.parametrize("category, scale, elevation, azimuth, yaw, tilt", CASES)
def test_recovers_a_known_similarity_of_a_prior_shaped_partial_view(estimator, category, scale, elevation,
                                                                     azimuth, yaw, tilt):
    R, t = table_pose(elevation, azimuth, yaw, tilt)
    points, normals, _, _, handle_pixels = render(category, R, t, scale)
    if category == "mug":
        assert handle_pixels > 100  # the handle is in view, so the full rotation is defined
    est = estimator.estimate_instance(points, normals, category, 1, {category: prior(category)}, rng=fresh_rng(0))
    rot, trans_cm, scale_err = errors(est, R, t, scale, category in Y_SYMMETRIC_CATEGORIES)
    assert rot < 10.0, f"{category}: rotation error {rot:.1f} deg"
    assert trans_cm < 1.0, f"{category}: translation error {trans_cm:.2f} cm"
    assert scale_err < 0.10, f"{category}: relative scale error {scale_err:.3f}"
    assert np.allclose(est.size, prior(category).max(0) - prior(category).min(0), atol=1e-6)
    assert np.array_equal(est.shape, prior(category))
    assert 0.0 <= est.score <= 1.0


def test_recovers_a_generic_orientation_without_normals(estimator):
    """A random rotation (no 'upright' anywhere) of a non-symmetric category; normals estimated."""
    R = Rotation.from_rotvec([0.9, -1.7, 0.6]).as_matrix()
    t = np.array([-0.04, 0.03, 0.75])
    points, _, _, _, _ = render("camera", R, t, 0.18, seed=3)
    est = estimator.estimate_instance(points, None, "camera", 4, {"camera": prior("camera")}, rng=fresh_rng(0))
    rot, trans_cm, scale_err = errors(est, R, t, 0.18, False)
    assert rot < 10.0 and trans_cm < 1.0 and scale_err < 0.10, (rot, trans_cm, scale_err)


def test_estimate_uses_the_view_depth_and_returns_one_estimate_per_instance(estimator):
    R, t = table_pose(45.0, 100.0, 40.0)
    points, normals, depth, mask, _ = render("can", R, t, 0.14)
    view = ViewObservation(
        depth=depth, intrinsics=K.astype(np.float32), camera_to_world=np.eye(4, dtype=np.float32),
        instance_mask=mask.astype(np.int32) * 7, instance_ids=np.array([7], np.int32),
        categories=np.array(["can"]), points=points[None], normals=normals[None],
        visible_pixels=np.array([int(mask.sum())], np.int32), bbox_2d=np.zeros((1, 4), np.int32))
    out = estimator.estimate(SceneObservation(index=0, views=[view]), {"can": prior("can")})
    assert len(out) == 1 and len(out[0]) == 1
    est = out[0][0]
    assert est.instance_id == 7 and est.category == "can"
    rot, trans_cm, scale_err = errors(est, R, t, 0.14, True)
    assert rot < 10.0 and trans_cm < 1.0 and scale_err < 0.10, (rot, trans_cm, scale_err)
    assert est.nocs_to_camera.shape == (4, 4)


def test_deterministic_for_a_seed_and_robust_to_outliers():
    R, t = table_pose(60.0, 10.0, 70.0)
    points, normals, _, _, _ = render("mug", R, t, 0.15, seed=5)
    rng = np.random.default_rng(0)
    outliers = rng.choice(len(points), 40, replace=False)  # ~4 % background points behind the mug
    points = points.copy()
    points[outliers] += np.array([0.0, 0.0, 0.05]) + rng.normal(scale=0.02, size=(40, 3))
    priors = {"mug": prior("mug")}
    a = IcpEstimator(seed=1).estimate_instance(points, normals, "mug", 1, priors, rng=fresh_rng(1))
    b = IcpEstimator(seed=1).estimate_instance(points, normals, "mug", 1, priors, rng=fresh_rng(1))
    assert np.array_equal(a.rotation, b.rotation) and np.array_equal(a.translation, b.translation)
    assert a.scale == b.scale and a.score == b.score
    rot, trans_cm, scale_err = errors(a, R, t, 0.15, True)  # handle mostly hidden at this yaw
    assert rot < 10.0 and trans_cm < 1.5 and scale_err < 0.15, (rot, trans_cm, scale_err)


def test_config_knobs_and_errors():
    fast = IcpEstimator(num_start_rotations=12, iterations=4, coarse_iterations=5, top_k=2, expand_best=1)
    assert fast.config.num_start_rotations == 12 and len(fast._starts) == 12
    R, t = table_pose(45.0, 0.0, 0.0)
    points, normals, _, _, _ = render("bottle", R, t, 0.25)
    est = fast.estimate_instance(points, normals, "bottle", 1, {"bottle": prior("bottle")}, rng=fresh_rng(0))
    assert np.isfinite(est.rotation).all() and est.scale > 0
    assert IcpConfig.from_dict({"yaw_offsets_deg": [0, 36]}).yaw_offsets_deg == (0.0, 36.0)
    assert len(IcpEstimator(yaw_offsets_deg=(0, 36))._starts) == 120
    with pytest.raises(ValueError, match="warp_speed"):
        IcpConfig.from_dict({"warp_speed": 9})
    with pytest.raises(ValueError, match="num_start_rotations"):
        IcpConfig(num_start_rotations=61)
    with pytest.raises(KeyError, match="no shape prior"):
        fast.estimate_instance(points, normals, "teapot", 1, {"bottle": prior("bottle")}, rng=fresh_rng(0))
    with pytest.raises(ValueError, match="at least 3"):
        fast.estimate_instance(points[:1], normals[:1], "bottle", 1, {"bottle": prior("bottle")}, rng=fresh_rng(0))


def test_config_goes_through_the_typed_loader(tmp_path):
    """IcpConfig is loaded like every other configuration: types checked, unknown keys and bad
    values named with the file and the key (issue 8, item 9)."""
    from selfsrpe.estimators.icp import load_icp_config
    from simgen.config import ConfigError

    with pytest.raises(ConfigError, match=r"iterations: expected an integer"):
        IcpConfig.from_dict({"iterations": "5"})
    with pytest.raises(ConfigError, match=r"iterations: expected an integer"):
        IcpConfig.from_dict({"iterations": 2.5})
    with pytest.raises(ConfigError, match=r"box_expansions: expected true/false"):
        IcpConfig.from_dict({"box_expansions": "yes"})
    with pytest.raises(ConfigError, match=r"scale_bounds: expected a list of 2"):
        IcpConfig.from_dict({"scale_bounds": [0.5, 1.0, 2.0]})
    with pytest.raises(ConfigError, match=r"symmetric_categories: unknown \['teapot'\]"):
        IcpConfig.from_dict({"symmetric_categories": ["bowl", "teapot"]})
    good = tmp_path / "icp.yaml"
    good.write_text("num_start_rotations: 12\nyaw_offsets_deg: [0, 36]\nscale_bounds: [0.7, 3]\nseed: 4\n")
    cfg = load_icp_config(good)
    assert (cfg.num_start_rotations, cfg.yaw_offsets_deg, cfg.scale_bounds, cfg.seed) == (12, (0.0, 36.0), (0.7, 3.0), 4)
    assert cfg.iterations == IcpConfig().iterations  # the rest keeps its defaults
    assert IcpEstimator(good, seed=9).config == dataclasses.replace(cfg, seed=9)
    bad = tmp_path / "bad.yaml"
    bad.write_text("num_start_rotations: 61\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: num_start_rotations = 61: accepted 1..60"):
        load_icp_config(bad)
    bad.write_text("warp_speed: 9\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: unknown key 'warp_speed'"):
        load_icp_config(bad)


# -- the upright term (the signal the network's pose score has: selfsrpe.model.pose_score) ------

FAST = dict(num_start_rotations=12, iterations=6, coarse_iterations=6, top_k=3, expand_best=1)


def table_camera(elevation_deg: float, azimuth_deg: float, distance: float = 0.8, offset=(0.03, -0.02)):
    """The camera -> world extrinsics (world z up) of ``table_pose``'s camera."""
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    eye = distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    aim = np.array([offset[0], offset[1], 0.0])
    return look_at(eye + aim, aim)


def one_view(category, R, t, s, camera_to_world, num_points=512):
    points, normals, depth, mask, _ = render(category, R, t, s, num_points=num_points)
    view = ViewObservation(
        depth=depth, intrinsics=K.astype(np.float32), camera_to_world=np.asarray(camera_to_world, np.float32),
        instance_mask=mask.astype(np.int32) * 3, instance_ids=np.array([3], np.int32),
        categories=np.array([category]), points=points[None], normals=normals[None],
        visible_pixels=np.array([int(mask.sum())], np.int32), bbox_2d=np.zeros((1, 4), np.int32))
    return SceneObservation(index=0, views=[view])


def same_estimate(a: InstanceEstimate, b: InstanceEstimate) -> bool:
    return (np.array_equal(a.rotation, b.rotation) and np.array_equal(a.translation, b.translation)
            and a.scale == b.scale and a.score == b.score)


def test_upright_weight_zero_is_the_plain_estimator_bit_for_bit():
    """Weight 0 (the default) with the view's up axis known gives exactly the estimate of the code
    path without any up axis (the estimator as it was before the term), and so does a positive
    weight when the up axis is unknown (non-finite extrinsics)."""
    R, t = table_pose(40.0, 60.0, 17.0, 5.0)
    camera = table_camera(40.0, 60.0)
    scene = one_view("mug", R, t, 0.15, camera)
    priors = {"mug": prior("mug")}
    view = scene.views[0]
    ctx = DepthContext(np.asarray(view.depth, np.float64), np.asarray(view.intrinsics, np.float64))
    plain = IcpEstimator(**FAST).estimate_instance(view.points[0], view.normals[0], "mug", 3, priors,
                                                   depth_context=ctx, rng=IcpEstimator(**FAST).instance_rng(0, 0, 3))
    zero = IcpEstimator(upright_weight=0.0, **FAST).estimate(scene, priors)[0][0]
    assert same_estimate(zero, plain)
    unknown = dataclasses.replace(view, camera_to_world=np.full((4, 4), np.nan, np.float32))
    blind = IcpEstimator(upright_weight=0.5, **FAST).estimate(SceneObservation(index=0, views=[unknown]), priors)
    assert same_estimate(blind[0][0], plain)
    assert up_in_camera(unknown.camera_to_world) is None and up_in_camera(None) is None


def test_upright_weight_picks_the_upright_one_of_an_ambiguous_flip():
    """A can (a top/bottom symmetric prior) seen almost from the side: its upside-down flip fits the
    partial view as well as the truth (here slightly better, so plain ICP picks it). With the
    view's up axis and ``upright_weight`` the upright hypothesis wins; the score stays the one of
    the plain cost of the chosen hypothesis."""
    R, t = table_pose(10.0, 30.0, 0.0)
    camera = table_camera(10.0, 30.0)
    up = up_in_camera(camera)
    assert np.allclose(up, camera[2, :3]) and R[:, 1] @ up > 0.999  # the can stands upright
    scene = one_view("can", R, t, 0.14, camera)
    priors = {"can": prior("can")}
    plain = IcpEstimator(**FAST).estimate(scene, priors)[0][0]
    upright = IcpEstimator(upright_weight=0.5, **FAST).estimate(scene, priors)[0][0]
    assert plain.rotation[:, 1] @ up < -0.9, "the case should be ambiguous: plain ICP chose the upright can"
    assert upright.rotation[:, 1] @ up > 0.99, upright.rotation[:, 1] @ up
    rot, trans_cm, scale_err = errors(upright, R, t, 0.14, True)
    assert rot < 10.0 and trans_cm < 1.0 and scale_err < 0.10, (rot, trans_cm, scale_err)
    # The score is exp(-cost / (confidence_scale * s)) of the cost without the upright term.
    est = IcpEstimator(upright_weight=0.5, **FAST)
    view = scene.views[0]
    ctx = DepthContext(np.asarray(view.depth, np.float64), np.asarray(view.intrinsics, np.float64))
    model = est._model("can", priors["can"])
    result = est.register(view.points[0], model, est.instance_rng(0, 0, 3), ctx, normals=view.normals[0],
                          symmetric=True, up=up)
    assert np.array_equal(result.rotation, upright.rotation)
    assert upright.score == float(np.clip(np.exp(-result.cost / (0.05 * result.scale)), 0.0, 1.0))
    i = int(np.argmin(result.selection_costs))
    assert result.cost == result.costs[i] and np.all(result.selection_costs >= result.costs)


def test_upright_weight_is_checked_and_loads_from_the_config_file():
    from simgen.config import ConfigError

    with pytest.raises(ConfigError, match=r"upright_weight = -0.5: accepted >= 0"):
        IcpConfig(upright_weight=-0.5)
    with pytest.raises(ConfigError, match=r"icp_upright.yaml: upright_weight"):
        IcpConfig.from_dict({"upright_weight": -1.0}, "icp_upright.yaml")
    with pytest.raises(ConfigError, match=r"upright_weight: expected a number"):
        IcpConfig.from_dict({"upright_weight": "strong"})
    from selfsrpe.estimators.icp import load_icp_config

    shipped = Path(__file__).resolve().parents[2] / "configs" / "icp_upright.yaml"
    assert load_icp_config(shipped) == IcpConfig(upright_weight=0.5)
    assert IcpConfig().upright_weight == 0.0


@pytest.mark.parametrize("category", ["can", "laptop"])
def test_polish_with_a_locked_rotation_refits_scale_and_translation_only(estimator, category):
    """From the true rotation with a 20 % scale error and a 2 cm offset, the rotation-locked polish
    keeps the rotation bit for bit and brings scale and translation back near the truth."""
    R, t = table_pose(45.0, 30.0, 10.0, 3.0)
    s = 0.2 if category == "can" else 0.4
    points, normals, depth, _, _ = render(category, R, t, s)
    ctx = DepthContext(depth.astype(np.float64), K)
    start_t, start_s = t + np.array([0.02, -0.01, 0.01]), 0.8 * s
    result = estimator.polish(points, normals, category, {category: prior(category)}, R[None], start_t[None],
                              np.array([start_s]), ctx, lock_rotation=True)
    assert np.array_equal(result.rotation, R)
    assert abs(result.scale - s) / s < 0.05, result.scale
    assert np.linalg.norm(result.translation - t) < 0.01, result.translation - t  # from 2.4 cm
    # unlocked, the same call may turn the rotation
    free = estimator.polish(points, normals, category, {category: prior(category)}, R[None], start_t[None],
                            np.array([start_s]), ctx)
    assert not np.array_equal(free.rotation, R)


def test_polish_errors_and_uncached_shapes(estimator):
    with pytest.raises(KeyError, match="no shape prior"):
        estimator.polish(np.zeros((10, 3)), None, "mug", {"can": prior("can")}, np.eye(3)[None], np.zeros((1, 3)),
                         np.ones(1))
    fresh = IcpEstimator(seed=0)
    R, t = table_pose(45.0, 30.0, 10.0)
    points, normals, _, _, _ = render("can", R, t, 0.2)
    fresh.polish(points, normals, "can", {"can": prior("can")[:500]}, R[None], t[None], np.array([0.2]),
                 lock_rotation=True, cache=False)
    assert fresh._models == {}  # a one-off shape is not kept
