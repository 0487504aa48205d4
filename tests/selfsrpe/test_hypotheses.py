import math

import torch

from selfsrpe.model.hypotheses import chamfer_squared, pose_shapes, select_hypotheses


def _rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_the_true_pair_wins_among_all_pairs():
    g = torch.Generator().manual_seed(0)
    shape = torch.rand(2, 64, 3, generator=g) - 0.5
    shape[:, :, 0] *= 2.0  # elongated, so rotations are distinguishable
    G = 6
    rotations = torch.stack([_rot_z(2 * math.pi * i / G) for i in range(G)]).expand(2, G, 3, 3).clone()
    translations = torch.zeros(2, G, 3) + torch.tensor([0.0, 0.0, 0.8])
    scales = torch.linspace(0.1, 0.35, G).expand(2, G).clone()
    truth = [(2, 4), (5, 1)]  # (pose index, scale index) per instance
    observed = torch.stack([pose_shapes(shape[k:k + 1], rotations[k:k + 1, [i]], translations[k:k + 1, [i]],
                                        scales[k:k + 1, [j]])[0, 0] for k, (i, j) in enumerate(truth)])
    sel = select_hypotheses(shape, rotations, translations, scales, observed, pairing="all")
    assert [(int(a), int(b)) for a, b in zip(sel.pose_index, sel.scale_index)] == truth
    assert torch.allclose(sel.distance, torch.zeros(2), atol=1e-6)  # float32 matmul-form distances
    diag = select_hypotheses(shape, rotations, translations, scales, observed, pairing="diagonal")
    assert torch.equal(diag.pose_index, diag.scale_index)


def test_chamfer_respects_the_mask():
    shape = torch.zeros(1, 1, 2, 3)
    obs = torch.tensor([[[0.0, 0, 0], [100.0, 0, 0]]])
    assert chamfer_squared(shape, obs, torch.tensor([[True, False]])).item() == 0.0
    assert chamfer_squared(shape, obs).item() > 1e3
