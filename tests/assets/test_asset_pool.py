"""The procedural asset pool: a category's instances depend on the seed and its name only."""

from __future__ import annotations

import numpy as np

from simgen.assets.library import build_asset_pool
from simgen.assets.seeds import name_key
from simgen.recipe import AssetsConfig

POOL = AssetsConfig(source="procedural", instances_per_category=2)


def assert_same_assets(a, b):
    assert [x.asset_id for x in a] == [y.asset_id for y in b]
    for x, y in zip(a, b):
        assert x.params == y.params, x.asset_id
        assert x.metric_scale == y.metric_scale, x.asset_id
        np.testing.assert_array_equal(x.mesh.vertices, y.mesh.vertices)
        np.testing.assert_array_equal(x.mesh.faces, y.mesh.faces)
        np.testing.assert_array_equal(x.part_labels, y.part_labels)


def test_a_categorys_assets_do_not_depend_on_the_other_categories_or_their_order():
    # Issue 8 (4): with seed 5, mug-0000 was 0.088 m tall for [mug, bottle] and 0.118 m for [bottle, mug].
    mug_first = build_asset_pool(POOL, ("mug", "bottle"), seed=5)
    bottle_first = build_asset_pool(POOL, ("bottle", "mug"), seed=5)
    mug_only = build_asset_pool(POOL, ("mug",), seed=5)
    assert_same_assets(mug_first.by_category["mug"], bottle_first.by_category["mug"])
    assert_same_assets(mug_first.by_category["mug"], mug_only.by_category["mug"])
    assert_same_assets(mug_first.by_category["bottle"], bottle_first.by_category["bottle"])


def test_more_instances_per_category_keep_the_first_ones_and_seeds_matter():
    two = build_asset_pool(POOL, ("can",), seed=5).by_category["can"]
    three = build_asset_pool(AssetsConfig(instances_per_category=3), ("can",), seed=5).by_category["can"]
    assert_same_assets(two, three[:2])
    other_seed = build_asset_pool(POOL, ("can",), seed=6).by_category["can"]
    assert two[0].params != other_seed[0].params
    assert two[0].params != two[1].params


def test_name_keys_are_stable_across_processes():
    # Pinned values (SHA-256 of the name): a key from Python's salted hash() would change per process.
    assert name_key("mug") == 7689748446535917217
    assert name_key("can") == 16748322859872508063
