"""A scene's estimate does not depend on which scenes were estimated before it (issue 8, item 3).

Each randomised estimator derives its generators from (seed, scene, view[, instance]) with
SeedSequence, so evaluating scenes 0, 1, 2 in order, in reverse, or scene 1 alone gives the same
estimates, bit for bit; and none of them touches numpy's or torch's global random state.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from selfsrpe.estimators.icp import IcpEstimator
from selfsrpe.estimators.network import NetworkEstimator
from selfsrpe.model.checkpoint import save_checkpoint
from selfsrpe.model.network import SelfSRPE
from simgen.dataset.observation_reader import ObservationReader
from model_fixtures import TINY

ORDERS = ([0, 1, 2], [2, 1, 0], [1])
FIELDS = ("rotation", "translation", "scale", "size", "shape", "score")


def _tiny_network(tmp_path):
    torch.manual_seed(0)  # the untrained weights only; estimation draws from its own generators
    path = tmp_path / "run" / "model.pt"
    save_checkpoint(SelfSRPE(TINY), path)
    return lambda: NetworkEstimator.from_checkpoint(path, seed=3)


def _fast_icp():
    return lambda: IcpEstimator(num_start_rotations=12, coarse_iterations=4, expand_best=1, top_k=2, iterations=4,
                                seed=3)


def _estimates(make_estimator, reader, order):
    """{(scene, view, instance id): estimate} from a fresh estimator that sees the scenes in ``order``."""
    estimator = make_estimator()
    priors = reader.priors()
    out = {}
    for index in order:
        for v, view in enumerate(estimator.estimate(reader.scene(reader.indices[index]), priors)):
            for e in view:
                out[(index, v, e.instance_id)] = e
    return out


@pytest.mark.parametrize("kind", ["network", "icp"])
def test_estimates_do_not_depend_on_the_order_or_subset_of_scenes(clean_dataset, tmp_path, kind):
    reader = ObservationReader(clean_dataset)
    make = _tiny_network(tmp_path) if kind == "network" else _fast_icp()
    numpy_state, torch_state = np.random.get_state()[1].copy(), torch.random.get_rng_state()
    runs = [_estimates(make, reader, order) for order in ORDERS]
    assert np.array_equal(np.random.get_state()[1], numpy_state), "the global numpy generator was used"
    assert torch.equal(torch.random.get_rng_state(), torch_state), "the global torch generator was used"
    forward, backward, subset = runs
    assert len(forward) > 3 and set(forward) == set(backward)
    assert set(subset) == {key for key in forward if key[0] == 1}
    for other in (backward, subset):
        for key, e in other.items():
            for field in FIELDS:
                assert np.array_equal(getattr(e, field), getattr(forward[key], field)), (kind, key, field)


def test_the_seed_and_the_scene_change_the_network_draws(clean_dataset, tmp_path):
    """Per-view generators: different seeds (or scenes) give different streams, the same give the same."""
    est = _tiny_network(tmp_path)()
    (a_np, a_t), (b_np, b_t), (c_np, c_t) = (est.view_generators(0, 0), est.view_generators(0, 0),
                                             est.view_generators(1, 0))
    assert a_np.random() == b_np.random() and torch.equal(torch.rand(4, generator=a_t), torch.rand(4, generator=b_t))
    assert a_np.random() != c_np.random() and not torch.equal(torch.rand(4, generator=a_t),
                                                              torch.rand(4, generator=c_t))
    with pytest.raises(ValueError, match="seed"):
        NetworkEstimator(est.model, seed=-1)


def test_dense_posed_shape_reports_the_whole_prior_and_keeps_the_pose(clean_dataset, tmp_path):
    """``dense_posed_shape``: the posed shape is the dataset's whole prior, not the batch's
    ``prior_points`` subsample the pose was fitted to; pose, scale and score stay the same."""
    torch.manual_seed(0)
    path = tmp_path / "run" / "model.pt"
    save_checkpoint(SelfSRPE(TINY), path)
    reader = ObservationReader(clean_dataset)
    priors, scene = reader.priors(), reader.scene(reader.indices[0])
    sparse, dense = (NetworkEstimator.from_checkpoint(path, seed=3, pose_shape="prior", table_contact=False,
                                                      silhouette_width=(), dense_posed_shape=flag).estimate(scene, priors)
                     for flag in (False, True))
    assert sum(len(v) for v in dense) > 0
    for view_sparse, view_dense in zip(sparse, dense):
        for a, b in zip(view_sparse, view_dense):
            assert len(a.posed_shape) == TINY.prior_points
            np.testing.assert_array_equal(b.posed_shape, np.asarray(priors[b.category], np.float32))
            for field in ("rotation", "translation", "scale", "score"):
                assert np.array_equal(getattr(a, field), getattr(b, field)), field
            extent = np.ptp(priors[b.category], axis=0)
            np.testing.assert_allclose(b.size, extent / np.linalg.norm(extent), rtol=1e-5)
