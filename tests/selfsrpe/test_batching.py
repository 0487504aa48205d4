"""From observed clouds to network batches: repeated points count once, as in ICP (issue 8, item 9)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from selfsrpe.data.clouds import distinct_point_indices
from selfsrpe.data.batching import InstanceBatch, view_batch
from selfsrpe.model.network import normalise_clouds
from simgen.dataset.observation_reader import ViewObservation


def _cloud_with_repeats(distinct: int = 20, total: int = 64, seed: int = 0):
    """``total`` points drawn with replacement from ``distinct`` ones, as simgen does for small
    instances; a few points are repeated many times so that repeats move the centroid."""
    rng = np.random.default_rng(seed)
    base = (rng.normal(size=(distinct, 3)) * [0.03, 0.02, 0.01] + [0.0, 0.0, 0.7]).astype(np.float32)
    normals = np.tile(np.array([[0.0, 0.0, -1.0]], np.float32), (distinct, 1))
    weights = np.r_[np.full(3, 10.0), np.ones(distinct - 3)]
    draw = np.r_[np.arange(distinct), rng.choice(distinct, total - distinct, p=weights / weights.sum())]
    return base, normals, base[draw], normals[draw]


def test_distinct_point_indices_keeps_each_finite_point_once():
    points = np.array([[1.0, 0, 0], [0, 0, 1], [1.0, 0, 0], [np.nan, 0, 0], [0, 0, 1], [0, 1, 0]])
    keep = distinct_point_indices(points)
    assert sorted(keep.tolist()) == [0, 1, 5] and len(set(map(tuple, points[keep]))) == 3
    reverse = points[::-1].copy()
    assert np.array_equal(reverse[distinct_point_indices(reverse)], points[keep])  # order-free
    with pytest.raises(ValueError, match="shape"):
        distinct_point_indices(np.zeros((4, 2)))


def test_a_batch_counts_repeated_points_once():
    base, base_normals, cloud, normals = _cloud_with_repeats()
    prior = np.zeros((32, 3), np.float32)
    batch = InstanceBatch.from_clouds([cloud], [normals], [prior], 64, np.random.default_rng(0))
    assert int(batch.mask.sum()) == len(base)
    kept = batch.points[0][batch.mask[0]].numpy()
    assert {tuple(p) for p in kept} == {tuple(p) for p in base}
    _, centroid, radius = normalise_clouds(batch.points.double(), batch.mask)
    assert np.allclose(centroid[0].numpy(), base.astype(np.float64).mean(0), atol=1e-9)
    centred = base.astype(np.float64) - base.astype(np.float64).mean(0)
    assert float(radius[0]) == pytest.approx(np.sqrt((centred ** 2).sum(1).mean()), rel=1e-9)
    # More distinct points than the batch holds: a subset of distinct points, never a repeat.
    _, _, big, big_normals = _cloud_with_repeats(distinct=100, total=300, seed=1)
    batch = InstanceBatch.from_clouds([big], [big_normals], [prior], 64, np.random.default_rng(0))
    assert int(batch.mask.sum()) == 64 and len({tuple(p) for p in batch.points[0].numpy()}) == 64


def test_the_network_path_sees_the_same_points_as_icp():
    base, base_normals, cloud, normals = _cloud_with_repeats(distinct=30)
    view = ViewObservation(
        depth=np.zeros((4, 4), np.float32), intrinsics=np.eye(3, dtype=np.float32),
        camera_to_world=np.eye(4, dtype=np.float32), instance_mask=np.zeros((4, 4), np.int32),
        instance_ids=np.array([3], np.int32), categories=np.array(["can"]), points=cloud[None], normals=normals[None],
        visible_pixels=np.array([30], np.int32), bbox_2d=np.zeros((1, 4), np.int32))
    batch, categories = view_batch(view, {"can": np.zeros((16, 3), np.float32)}, 64, 8, np.random.default_rng(0))
    kept = batch.points[0][batch.mask[0]].numpy()
    assert categories == ["can"] and len(kept) == 30
    assert np.array_equal(kept, cloud[distinct_point_indices(cloud)])  # exactly ICP's cloud, in its order
    assert torch.equal(batch.normals[0][batch.mask[0]], torch.from_numpy(normals[distinct_point_indices(cloud)]))


def test_batching_is_shared_ground_for_estimators_and_trainers():
    """selfsrpe.data.batching needs neither an estimator nor anything that reads ground truth, so a
    trainer imports it as the network estimator does (issue 8, item 10)."""
    import subprocess
    import sys

    code = ("import sys, selfsrpe.data.batching as b; "
            "bad = sorted(m for m in sys.modules if m.startswith(('selfsrpe.estimators', 'selfsrpe.evaluation')) "
            "or m == 'simgen.dataset.ground_truth_reader'); "
            "assert not bad, bad; assert b.InstanceBatch and b.view_batch")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    from selfsrpe.estimators import network
    assert network.view_batch is view_batch
