"""Colour (issue 12, item 1): the RGB image, per-point colours, and the one-pass render.

Colour is drawn from a stream of its own, so with it on the depth, points and ground truth are
those of colour off; the amodal counts by ray casting agree with one full-resolution pass per
object; and a colour model reads the points' colours.
"""

from __future__ import annotations

import collections
import dataclasses

import numpy as np
import pytest
import torch
import trimesh

from conftest import tiny
from simgen.appearance import SURFACE_TABLE_TOP, appearance_rng, draw_appearance
from simgen.assets.user_meshes import load_user_meshes
from simgen.camera import Intrinsics, sample_camera_to_world
from simgen.config import ConfigError
from simgen.dataset import layout
from simgen.dataset.manifest import file_sha256
from simgen.dataset.npz import read_npz
from simgen.dataset.observation_reader import ObservationReader
from simgen.dataset.verify import colour_problems, verify_dataset
from simgen.generate import generate_dataset, prepare_dataset
from simgen.pipeline import SceneGenerator, scene_rng
from simgen.recipe import HSVRange, recipe_from_mapping
from simgen.render import DepthRenderer, table_and_floor
from simgen.scene import Scene, SceneObject
from simgen.transforms import make_transform

SEED = 11  # the seed of conftest's clean_dataset: the same assets, so the collision cache is shared
TEXTURES = {"none": 1.0, "stripes": 1.0, "checker": 1.0, "noise": 1.0}
#: Largest error of the ray-cast visible fraction against full-resolution passes (see simgen.render).
VISIBLE_FRACTION_TOLERANCE = 0.002


def coloured(recipe, **appearance):
    return dataclasses.replace(recipe, appearance=dataclasses.replace(recipe.appearance, enabled=True, **appearance))


def uncoloured(recipe):
    return dataclasses.replace(recipe, appearance=dataclasses.replace(recipe.appearance, enabled=False))


@pytest.fixture(scope="module")
def colour_runs(tmp_path_factory, cache_dir):
    """The same 3 scenes with colour on (1 and 2 workers) and off (1 worker)."""
    root = tmp_path_factory.mktemp("colour")
    recipe = tiny("tabletop", objects__count=(4, 6))
    runs = {}
    for name, r, workers in (("on1", coloured(recipe, textures=TEXTURES), 1), ("on2", coloured(recipe, textures=TEXTURES), 2),
                             ("off", uncoloured(recipe), 1)):
        generate_dataset(r, root / name, num_scenes=3, seed=SEED, workers=workers, cache_dir=cache_dir, progress=False)
        runs[name] = root / name
    return runs


def test_colour_is_byte_identical_across_workers_and_changes_no_other_array(colour_runs):
    for i in range(3):
        one, two = (layout.observation_path(colour_runs[k], i) for k in ("on1", "on2"))
        assert file_sha256(one) == file_sha256(two), f"scene {i}: colour observations differ between 1 and 2 workers"
        on, off = read_npz(one), read_npz(layout.observation_path(colour_runs["off"], i))
        assert set(on) - set(off) == {"view_0/rgb", "view_0/point_rgb"} and set(off) <= set(on)
        for key in off:
            assert np.array_equal(on[key], off[key]), f"scene {i}: {key} changed when colour was turned on"
        # ground truth (poses, visible fractions, clean masks) is the same file
        assert file_sha256(layout.ground_truth_path(colour_runs["on1"], i)) == \
            file_sha256(layout.ground_truth_path(colour_runs["off"], i))
    assert verify_dataset(colour_runs["on1"]).ok and verify_dataset(colour_runs["off"]).ok


def test_point_colours_are_the_colours_of_their_pixels(colour_runs):
    reader = ObservationReader(colour_runs["on1"])
    checked = 0
    for i in reader.indices:
        view = reader.scene(i).views[0]
        assert view.rgb.dtype == np.uint8 and view.rgb.shape == view.depth.shape + (3,)
        assert view.point_rgb.dtype == np.uint8 and view.point_rgb.shape == view.points.shape
        K = view.intrinsics
        for k in range(len(view.instance_ids)):
            p = view.points[k].astype(np.float64)
            u = np.rint(K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2]).astype(int)
            v = np.rint(K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]).astype(int)
            assert np.all(view.instance_mask[v, u] == view.instance_ids[k])
            assert np.array_equal(view.point_rgb[k], view.rgb[v, u])
            checked += 1
    assert checked >= 6
    # verify's check notices a point colour that is not its pixel's, and colour the recipe lacks
    path = layout.observation_path(colour_runs["on1"], 0)
    data = read_npz(path)
    assert colour_problems(path, 0, data, True) == []
    data["view_0/point_rgb"] = data["view_0/point_rgb"] ^ np.uint8(1)
    (problem,) = colour_problems(path, 0, data, True)
    assert "point colours differ from the view_0/rgb pixel" in problem.message
    assert "appearance.enabled is false" in colour_problems(path, 0, data, False)[0].message


def test_objects_differ_from_the_table_and_textures_stick_to_objects(tmp_path, cache_dir):
    grey = HSVRange(hue=(0.0, 0.0), saturation=(0.0, 0.0), value=(0.5, 0.5))
    vivid = HSVRange(hue=(0.0, 1.0), saturation=(1.0, 1.0), value=(1.0, 1.0))
    recipe = coloured(tiny("tabletop", objects__count=(3, 4)), objects=vivid, table=grey, floor=grey,
                      textures={"checker": 1.0})
    pool = prepare_dataset(tmp_path / "d", recipe, SEED, cache_dir, workers=1)
    gen = SceneGenerator(recipe, pool, SEED, cache_dir)
    try:
        result = gen.generate(0)
        rgb, mask = result.observation["view_0/rgb"].astype(int), result.ground_truth["view_0/instance_mask_clean"]
        view = gen.renderer.render(Scene(0, []), np.eye(4))  # sanity: an empty scene renders
        assert view.rgb is None
    finally:
        gen.close()
    chroma = rgb.max(-1) - rgb.min(-1)
    table = (mask == 0) & (result.observation["view_0/depth"] > 0)
    assert table.sum() > 1000 and np.all(chroma[table] == 0), "grey table and floor pixels must stay grey"
    for inst in np.unique(mask[mask > 0]):
        pixels = mask == inst
        if pixels.sum() < 50:
            continue
        assert np.mean(chroma[pixels] > 0) > 0.95, f"instance {inst}: saturated material but grey pixels"
        # a checker of two drawn colours: the instance shows more than one hue
        hues = {tuple(c) for c in (rgb[pixels] // 64).reshape(-1, 3)}
        assert len(hues) >= 2, f"instance {inst}: checker texture shows one colour"


def test_colour_draws_come_from_their_own_stream():
    recipe = coloured(tiny("tabletop"), textures=TEXTURES)
    scene = Scene(0, [])
    a = draw_appearance(recipe.appearance, scene, appearance_rng(SEED, 3))
    b = draw_appearance(recipe.appearance, scene, appearance_rng(SEED, 3))
    c = draw_appearance(recipe.appearance, scene, appearance_rng(SEED, 4))
    assert np.array_equal(a.light_directions, b.light_directions) and np.array_equal(a.table, b.table)
    assert not np.array_equal(a.table, c.table)
    # the stream is none of the scene's and the view's streams
    assert appearance_rng(SEED, 3).random() not in (scene_rng(SEED, 3).random(),
                                                    np.random.default_rng(np.random.SeedSequence([SEED, 3, 0])).random())


def _tiny_renderer(recipe):
    cam = recipe.camera
    return DepthRenderer(Intrinsics(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy), recipe.table,
                         cam.znear, cam.zfar)


def test_ray_cast_visible_fraction_matches_a_full_pass_per_object(tmp_path, cache_dir):
    errors = []
    for name in ("pile", "tabletop"):
        recipe = tiny(name, objects__count=(4, 6))
        pool = prepare_dataset(tmp_path / name, recipe, SEED, cache_dir, workers=1)
        gen = SceneGenerator(recipe, pool, SEED, cache_dir)
        cam = recipe.camera
        try:
            for index in range(3):
                rng = scene_rng(SEED, index)
                scene = gen.settle_scene(index, rng, collections.Counter())
                pose = sample_camera_to_world(rng, cam.distance, cam.elevation, cam.azimuth, cam.look_at_jitter, np.zeros(3))
                fast = gen.renderer.render(scene, pose, amodal=True)
                exact = gen.renderer.render(scene, pose, amodal=True, amodal_method="exact")
                assert np.array_equal(fast.depth, exact.depth) and np.array_equal(fast.instance_ids, exact.instance_ids)
                visible = np.bincount(exact.instance_ids.ravel(), minlength=256)
                for inst, count in exact.amodal_pixels.items():
                    if count:
                        errors.append(abs(visible[inst] / fast.amodal_pixels[inst] - visible[inst] / count))
        finally:
            gen.close()
    assert len(errors) >= 20 and max(errors) <= VISIBLE_FRACTION_TOLERANCE, max(errors)


def test_the_split_table_renders_the_depth_of_the_whole_table(tmp_path, cache_dir):
    import pyrender

    recipe = tiny("tabletop")
    pool = prepare_dataset(tmp_path / "d", recipe, SEED, cache_dir, workers=1)
    gen = SceneGenerator(recipe, pool, SEED, cache_dir)
    try:
        rng = scene_rng(SEED, 0)
        scene = gen.settle_scene(0, rng, collections.Counter())
        cam = recipe.camera
        pose = sample_camera_to_world(rng, cam.distance, cam.elevation, cam.azimuth, cam.look_at_jitter, np.zeros(3))
        split = gen.renderer.render(scene, pose)
        assert np.any(split.surface_ids == SURFACE_TABLE_TOP)
        gen.renderer._static = [(pyrender.Mesh.from_trimesh(m), 0) for m in table_and_floor(recipe.table)]
        whole = gen.renderer.render(scene, pose)
    finally:
        gen.close()
    assert np.array_equal(split.depth, whole.depth) and np.array_equal(split.instance_ids, whole.instance_ids)


def test_a_user_mesh_shows_its_own_colours(tmp_path):
    can = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=32)
    can.apply_transform(make_transform(rotation=trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])[:3, :3]))
    can.visual.face_colors = np.tile([20, 200, 40, 255], (len(can.faces), 1))  # green
    (tmp_path / "can").mkdir()
    can.export(tmp_path / "can" / "green.ply")
    pool = load_user_meshes(tmp_path, seed=0, categories=["can"])
    (asset,) = pool.assets
    assert asset.corner_colours is not None and np.all(asset.corner_colours == [20, 200, 40])
    recipe = coloured(tiny("tabletop"), objects=HSVRange(hue=(0.0, 0.0), saturation=(1.0, 1.0), value=(1.0, 1.0)))
    renderer = _tiny_renderer(recipe)
    try:
        lift = -float(asset.mesh.bounds[0, 2]) * asset.metric_scale
        scene = Scene(0, [SceneObject(1, asset, make_transform(translation=[0, 0, lift]))])
        pose = sample_camera_to_world(np.random.default_rng(0), (0.5, 0.5), (np.radians(50),) * 2, (0.0, 0.0), 0.0,
                                      np.zeros(3))
        appearance = draw_appearance(recipe.appearance, scene, appearance_rng(0, 0))
        view = renderer.render(scene, pose, appearance=appearance)
        own = view.rgb[view.instance_ids == 1].astype(int)
        off = dataclasses.replace(recipe.appearance, use_mesh_colours=False)
        drawn = renderer.render(scene, pose, appearance=draw_appearance(off, scene, appearance_rng(0, 0)))
        red = drawn.rgb[drawn.instance_ids == 1].astype(int)
    finally:
        renderer.close()
    assert len(own) > 100
    assert np.mean(own[:, 1] > own[:, 0] + 20) > 0.9, "the file's green faces should show green"
    assert np.mean(red[:, 0] > red[:, 1] + 20) > 0.9, "use_mesh_colours: false shows the drawn (red) colour"


def test_appearance_section_is_typed_and_checked():
    base = {"appearance": {"enabled": True, "textures": {"stripes": 1.0}, "categories": {"mug": {"hue": [0.9, 1.1]}}}}
    r = recipe_from_mapping(base)
    assert r.appearance.categories["mug"].hue == (0.9, 1.1) and hash(r)
    for bad, match in (({"textures": {"plaid": 1.0}}, "unknown texture 'plaid'"),
                       ({"objects": {"saturation": [0.5, 1.5]}}, r"appearance.objects.saturation"),
                       ({"categories": {"cup": {}}}, "unknown category 'cup'"),
                       ({"lights": {"count": [3, 1]}}, r"lights.count"),
                       ({"textures": {"none": 0.0}}, "all zero"),
                       ({"colour": True}, "unknown key 'colour'")):
        with pytest.raises(ConfigError, match=match):
            recipe_from_mapping({"appearance": bad})
    with pytest.raises(ValueError, match="renders no colour"):
        SceneGenerator(coloured(tiny("tabletop")), None, 0, renderer="tiny")


def TINY_PLAIN(config):
    return dataclasses.replace(config, encoder=dataclasses.replace(config.encoder, colour_channels=0))


def test_a_colour_model_estimates_on_colour_data_and_refuses_data_without(colour_runs, tmp_path):
    from selfsrpe.data.batching import view_batch
    from selfsrpe.estimators.network import NetworkEstimator
    from selfsrpe.model.checkpoint import save_checkpoint
    from selfsrpe.model.network import SelfSRPE
    from selfsrpe.training.batches import check_pool_colours
    from selfsrpe.training.observed import ObservedPool

    from selfsrpe.model.config import DenoiserConfig, EncoderConfig, ModelConfig

    config = ModelConfig(  # tiny sizes for speed (as tests/selfsrpe/model_fixtures.TINY), RGB in
        observed_points=64, prior_points=32, shape_points=32, fast_steps=3, selection_points=16,
        encoder=EncoderConfig(channels=8, radii=(0.6, 0.8, 1.1, 1.5), neighbours=8, kernel_points=5, seed_neighbours=4,
                              embedding_neighbours=6, attention_heads=2, latent_channels=8, head_channels=8,
                              colour_channels=3),
        denoiser=DenoiserConfig(channels=8, radii=(0.5, 0.7, 0.9, 1.2), neighbours=6, kernel_points=4, time_channels=8))
    torch.manual_seed(0)
    save_checkpoint(SelfSRPE(config), tmp_path / "m" / "model.pt")
    estimator = NetworkEstimator.from_checkpoint(tmp_path / "m" / "model.pt", seed=1)
    reader = ObservationReader(colour_runs["on1"])
    priors = reader.priors()
    view = reader.scene(0).views[0]
    estimates = estimator.estimate_view(view, priors, 0, 0)
    assert len(estimates) == len(view.instance_ids) > 0 and all(np.isfinite(e.translation).all() for e in estimates)
    batch, _ = view_batch(view, priors, 64, 32, np.random.default_rng(0), colour_channels=3)
    plain, _ = view_batch(view, priors, 64, 32, np.random.default_rng(0))
    assert torch.equal(batch.points, plain.points) and plain.colours is None  # the same draw
    k = 0  # the batch's colours are those of its points: (point, colour) pairs of the view
    pairs = {tuple(np.round(p, 6)) + tuple(c) for p, c in zip(view.points[k], view.point_rgb[k])}
    for p, c, m in zip(batch.points[k].numpy(), batch.colours[k].numpy(), batch.mask[k].numpy()):
        if m:
            assert tuple(np.round(p, 6)) + tuple(np.round(c * 255).astype(int)) in pairs
    grey = ObservationReader(colour_runs["off"]).scene(0).views[0]
    with pytest.raises(ValueError, match="have none .*appearance.enabled: true"):
        estimator.estimate_view(grey, priors, 0, 0)
    pool = ObservedPool([colour_runs["on1"]], progress=False)
    assert all(x.colours is not None and x.colours.shape == x.points.shape for x in pool.instances)
    check_pool_colours(pool, config)
    # a training step's batch carries colours: observed slots their points', self-renders borrowed ones
    from selfsrpe.training.batches import build_step_batch
    from selfsrpe.training.config import RenderConfig
    from selfsrpe.training.self_render import PriorRenderer

    renderer = PriorRenderer(pool.priors, RenderConfig())
    step = build_step_batch(pool, renderer, config, 0, "pretrain", 0, 2, [0, 1, 2, 3])
    plain_step = build_step_batch(pool, renderer, TINY_PLAIN(config), 0, "pretrain", 0, 2, [0, 1, 2, 3])
    assert step.batch.colours.shape == step.batch.points.shape[:2] + (3,) and plain_step.batch.colours is None
    assert torch.equal(step.batch.points, plain_step.batch.points)  # colours change no other draw
    known = {tuple(c) for x in pool.instances for c in np.round(x.colours * 255).astype(int)}
    for row in range(4):
        got = {tuple(c) for c in np.round(step.batch.colours[row][step.batch.mask[row]].numpy() * 255).astype(int)}
        assert got <= known
    with pytest.raises(ValueError, match="has no point colours"):
        check_pool_colours(ObservedPool([colour_runs["off"]], progress=False), config)
