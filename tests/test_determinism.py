"""Same seed, same dataset: whatever the worker count, the order, the history and the cache.

Bullet's state depends on what a client simulated before (body ids, the broadphase pair cache),
so a scene settled after others could differ from the same scene settled first by ~1e-5 m,
flip a mask pixel and, with a draw that was not stable, redraw its whole cloud.
"""

import collections
import shutil

import numpy as np
import pytest

from conftest import tiny
from simgen.dataset import layout
from simgen.dataset.manifest import file_sha256
from simgen.generate import generate_dataset, prepare_dataset
from simgen.observations import extract_instances, stable_pixel_draw
from simgen.pipeline import SceneGenerator, scene_rng
from simgen.dataset.npz import read_npz

SEED = 7


def _settled_poses(recipe, pool, cache_dir, order):
    generator = SceneGenerator(recipe, pool, SEED, cache_dir)
    try:
        poses = {}
        for i in order:
            scene = generator.settle_scene(i, scene_rng(SEED, i), collections.Counter())
            poses[i] = np.stack([o.nocs_to_world for o in scene.objects])
        return poses
    finally:
        generator.close()


def test_a_scene_settles_the_same_whatever_was_settled_before(tmp_path, cache_dir):
    recipe = tiny("tabletop", objects__count=(6, 8))
    pool = prepare_dataset(tmp_path / "d", recipe, SEED, cache_dir, workers=1)
    n = 12
    forward = _settled_poses(recipe, pool, cache_dir, range(n))
    backward = _settled_poses(recipe, pool, cache_dir, reversed(range(n)))
    for i in range(n):
        alone = _settled_poses(recipe, pool, cache_dir, [i])[i]
        assert np.array_equal(forward[i], alone), f"scene {i}: settled after scenes 0..{i - 1} != settled alone"
        assert np.array_equal(backward[i], alone), f"scene {i}: settled after scenes {n - 1}..{i + 1} != settled alone"


def _file_hashes(root, n):
    return {i: (file_sha256(layout.observation_path(root, i)), file_sha256(layout.ground_truth_path(root, i)))
            for i in range(n)}


def test_dataset_is_identical_across_workers_order_subsets_and_cache(tmp_path):
    recipe = tiny("tabletop", objects__count=(5, 7))
    n = 8
    cold = tmp_path / "cache"  # cold for the first run, warm for the others
    generate_dataset(recipe, tmp_path / "one", num_scenes=n, seed=SEED, workers=1, cache_dir=cold, progress=False)
    reference = _file_hashes(tmp_path / "one", n)
    generate_dataset(recipe, tmp_path / "two", num_scenes=n, seed=SEED, workers=2, cache_dir=cold, progress=False)
    assert _file_hashes(tmp_path / "two", n) == reference, "workers=2 (warm cache) differs from workers=1 (cold)"
    # Another history: scenes 6, 2 and 5 remade by a fresh process after the others, by resume.
    shutil.copytree(tmp_path / "one", tmp_path / "resumed")
    for i in (6, 2, 5):
        layout.observation_path(tmp_path / "resumed", i).unlink()
    with pytest.warns(UserWarning, match="writing scene_00000[256] again"):
        generate_dataset(recipe, tmp_path / "resumed", num_scenes=n, seed=SEED, workers=1, cache_dir=cold,
                         progress=False, resume=True)
    assert _file_hashes(tmp_path / "resumed", n) == reference
    # A subset: the first three scenes of a smaller dataset are those of the larger one.
    generate_dataset(recipe, tmp_path / "few", num_scenes=3, seed=SEED, workers=1, cache_dir=tmp_path / "cold2",
                     progress=False)
    assert _file_hashes(tmp_path / "few", 3) == {i: reference[i] for i in range(3)}


def test_one_pixel_more_changes_at_most_one_point():
    rng = np.random.default_rng(0)
    priorities = rng.random(500)
    base = stable_pixel_draw(priorities[:-1], 256)
    more = stable_pixel_draw(priorities, 256)
    assert len(set(base.tolist()) ^ set(more.tolist())) <= 2  # one in, one out
    # fewer pixels than points: all are used, in priority order, repeated
    few = stable_pixel_draw(priorities[:10], 25)
    assert sorted(set(few.tolist())) == list(range(10)) and np.array_equal(few[:10], few[10:20])


def test_a_flipped_mask_pixel_moves_one_cloud_point_not_the_cloud():
    h, w = 60, 80
    depth = np.full((h, w), 1.0, np.float32)
    mask = np.zeros((h, w), np.int32)
    mask[10:40, 10:40] = 1  # 900 pixels
    mask[10:40, 40:70] = 2
    K = np.array([[100.0, 0, w / 2], [0, 100.0, h / 2], [0, 0, 1]])
    kw = dict(K=K, categories={1: "can", 2: "mug"}, points_per_instance=256, min_visible_pixels=10)
    before = extract_instances(depth, mask, rng=np.random.default_rng(3), **kw)
    flipped = mask.copy()
    flipped[20, 40] = 1  # one pixel of instance 2 now belongs to instance 1
    after = extract_instances(depth, flipped, rng=np.random.default_rng(3), **kw)
    for b, a in zip(before, after):
        old, new = {tuple(p) for p in b.points.tolist()}, {tuple(p) for p in a.points.tolist()}
        assert len(old ^ new) <= 2, f"instance {b.instance_id}: {len(old - new)} of 256 points changed"


def test_ground_truth_dense_points_do_not_depend_on_the_other_categories(tmp_path, cache_dir):
    for name, categories in (("a", ("mug", "bottle")), ("b", ("mug",))):
        prepare_dataset(tmp_path / name, tiny("tabletop", objects__categories=categories), SEED, cache_dir, workers=1)
    for asset in ("mug-0000", "mug-0001"):
        a = read_npz(layout.gt_asset_path(tmp_path / "a", asset))
        b = read_npz(layout.gt_asset_path(tmp_path / "b", asset))
        assert np.array_equal(a["vertices"], b["vertices"]), f"{asset}: the pool itself moved"
        assert np.array_equal(a["dense_points"], b["dense_points"]), f"{asset}: dense points moved with the other categories"
