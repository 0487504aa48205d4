"""Shape-guided sampling and the ablation's alternatives pick what they say they pick."""

import pytest
import torch

from selfsrpe.model.sampling import kept_mask, sample_points, shape_guided_sample, uniform_sample
from selfsrpe.model.transformer import generate_seeds


def test_sgs_takes_half_by_feature_distance_and_half_by_attention():
    prior = torch.zeros(1, 4, 2)
    prior[0, :, 0] = 1.0  # every prior feature is (1, 0)
    feats = torch.zeros(1, 8, 2)
    feats[0, :, 0] = torch.tensor([1.0, 0.9, -3.0, 0.0, 5.0, 4.0, -2.0, 0.5])  # distance to prior: |f - 1|
    mask = torch.ones(1, 8, dtype=torch.bool)
    kept = shape_guided_sample(feats, mask, prior, 4)[0].tolist()
    assert sorted(kept[:2]) == [0, 1]  # the two closest in feature space
    assert sorted(kept[2:]) == [4, 5]  # then the largest attention score f . f_r among the rest


def test_sgs_never_picks_padding_while_valid_points_remain():
    g = torch.Generator().manual_seed(0)
    feats, prior = torch.randn(2, 20, 4, generator=g), torch.randn(2, 6, 4, generator=g)
    mask = torch.ones(2, 20, dtype=torch.bool)
    mask[1, 9:] = False
    feats[1, 9:] = 0.0  # padding that would otherwise look attractive
    kept = shape_guided_sample(feats, mask, prior, 8)
    assert mask[1, kept[1]].all() and len(set(kept[1].tolist())) == 8
    kept = shape_guided_sample(feats, mask, prior, 12)  # more than instance 1 holds
    assert mask[1, kept[1]].sum() == 9


def test_uniform_random_and_fps_modes():
    g = torch.Generator().manual_seed(1)
    xyz, feats, prior = torch.rand(2, 16, 3, generator=g), torch.randn(2, 16, 4, generator=g), torch.randn(2, 3, 4)
    mask = torch.ones(2, 16, dtype=torch.bool)
    mask[0, 10:] = False
    assert uniform_sample(mask, 5)[1].tolist() == [0, 3, 6, 9, 12]
    assert mask[0, uniform_sample(mask, 5)[0]].all()
    a = sample_points("random", xyz, feats, mask, prior, 6, torch.Generator().manual_seed(5))
    b = sample_points("random", xyz, feats, mask, prior, 6, torch.Generator().manual_seed(5))
    c = sample_points("random", xyz, feats, mask, prior, 6, torch.Generator().manual_seed(6))
    assert torch.equal(a, b) and not torch.equal(a, c) and mask[0, a[0]].all()
    with pytest.raises(ValueError, match="random"):  # never torch's global generator
        sample_points("random", xyz, feats, mask, prior, 6)
    fps = sample_points("fps", xyz, feats, mask, prior, 4)
    assert fps[:, 0].tolist() == [0, 0] and mask[0, fps[0]].all()
    with pytest.raises(ValueError, match="accepted: shape_guided"):
        sample_points("grid", xyz, feats, mask, prior, 4)


def test_seed_points_sit_among_their_most_correlated_observed_points():
    xyz = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [0.0, 5, 0], [0.0, 0, 9]]])
    feats = torch.tensor([[[1.0, 0], [1.0, 0], [0.0, 1], [-1.0, 0]]])
    prior = torch.tensor([[[10.0, 0], [0.0, 10]]])
    mask = torch.ones(1, 4, dtype=torch.bool)
    seeds = generate_seeds(xyz, feats, mask, prior, k=2)
    assert torch.allclose(seeds[0, 0], torch.tensor([0.5, 0.0, 0.0]), atol=1e-4)  # points 0 and 1, equal weight
    assert seeds[0, 1, 1] > 4.9  # point 2 dominates the second prior point's references
    mask[0, 2] = False
    assert generate_seeds(xyz, feats, mask, prior, k=2)[0, 1, 1] == 0.0  # padding never becomes a reference


def test_kept_mask_counts_a_repeated_point_once():
    mask = torch.tensor([[True, True, False, True]])
    index = torch.tensor([[3, 0, 3, 2, 0, 1]])
    assert kept_mask(mask, index).tolist() == [[True, True, False, False, False, True]]
