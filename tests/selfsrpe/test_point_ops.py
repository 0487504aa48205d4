import torch

from selfsrpe.model.point_ops import ball_query, farthest_point_sample, gather_points, knn


def test_fps_spreads_out_and_skips_padding():
    line = torch.linspace(0, 1, 11).view(1, 11, 1) * torch.tensor([1.0, 0, 0])
    idx = farthest_point_sample(line, 3)
    assert sorted(idx[0].tolist()) == [0, 5, 10]
    mask = torch.ones(1, 11, dtype=torch.bool)
    mask[0, 8:] = False  # points 8..10 are padding
    idx = farthest_point_sample(line, 3, mask)
    assert set(idx[0].tolist()) <= set(range(8)) and 7 in idx[0].tolist()


def test_fps_is_batched_and_deterministic():
    g = torch.Generator().manual_seed(0)
    xyz = torch.rand(4, 200, 3, generator=g)
    a, b = farthest_point_sample(xyz, 16), farthest_point_sample(xyz, 16)
    assert torch.equal(a, b) and a.shape == (4, 16)
    assert all(len(set(row.tolist())) == 16 for row in a)


def test_knn_matches_brute_force_and_respects_mask():
    g = torch.Generator().manual_seed(1)
    q, r = torch.rand(2, 5, 3, generator=g), torch.rand(2, 30, 3, generator=g)
    idx, dist = knn(q, r, 4)
    brute = torch.cdist(q, r).topk(4, largest=False)
    assert torch.equal(idx, brute.indices) and torch.allclose(dist, brute.values ** 2, atol=1e-6)
    mask = torch.ones(2, 30, dtype=torch.bool)
    mask[:, brute.indices[0, 0, 0]] = False
    idx_m, _ = knn(q, r, 4, mask)
    assert brute.indices[0, 0, 0] not in idx_m[0, 0].tolist()


def test_ball_query_masks_points_outside_the_radius():
    ref = torch.tensor([[[0.0, 0, 0], [0.1, 0, 0], [0.5, 0, 0], [2.0, 0, 0]]])
    idx, inside = ball_query(torch.zeros(1, 1, 3), ref, radius=0.2, k=3)
    assert idx[0, 0, :2].tolist() == [0, 1] and inside[0, 0].tolist() == [True, True, False]
    assert idx[0, 0, 2].item() == 0  # padded with the nearest


def test_gather_points():
    values = torch.arange(12.0).view(1, 4, 3)
    assert torch.equal(gather_points(values, torch.tensor([[[3, 0]]])), values[:, [3, 0]].view(1, 1, 2, 3))
