"""The group layers are exactly equivariant: rotating the input by a group element permutes the
group axis by left translation; translating it changes nothing."""

import pytest
import torch

from selfsrpe.geometry.rotation_group import icosahedral_group
from selfsrpe.model.group_layers import (GroupConv, GroupLiftingPointConv, icosahedron_kernel_points,
                                         left_translation_permutation)
from selfsrpe.model.point_ops import ball_query, farthest_point_sample

R = torch.as_tensor(icosahedral_group().rotations.copy(), dtype=torch.float64)


def _lift(layer, xyz, feats):
    centres_idx = farthest_point_sample(xyz, 16)
    centres = torch.gather(xyz, 1, centres_idx[..., None].expand(-1, -1, 3))
    idx, mask = ball_query(centres, xyz, radius=0.3, k=12)
    return layer(xyz, feats, centres, idx, mask)


@pytest.fixture
def cloud():
    g = torch.Generator().manual_seed(0)
    return torch.rand(2, 128, 3, generator=g, dtype=torch.float64) - 0.5, torch.rand(2, 128, 4, generator=g,
                                                                                      dtype=torch.float64)


@pytest.mark.parametrize("h", [1, 13, 40, 59])
def test_lifting_conv_permutes_the_group_axis_under_group_rotations(cloud, h):
    torch.manual_seed(0)
    layer = GroupLiftingPointConv(4, 6, radius=0.25).double()
    xyz, feats = cloud
    out = _lift(layer, xyz, feats)
    rotated = _lift(layer, xyz @ R[h].T, feats)
    assert torch.allclose(rotated, out[..., left_translation_permutation(h)], atol=1e-10)
    assert not torch.allclose(rotated, out, atol=1e-6), "the test needs a non-trivial permutation"


def test_lifting_conv_ignores_translation(cloud):
    torch.manual_seed(0)
    layer = GroupLiftingPointConv(4, 6, radius=0.25).double()
    xyz, feats = cloud
    assert torch.allclose(_lift(layer, xyz + torch.tensor([0.3, -2.0, 5.0], dtype=torch.float64), feats),
                          _lift(layer, xyz, feats), atol=1e-10)


@pytest.mark.parametrize("h", [7, 30])
def test_group_conv_commutes_with_left_translation(h):
    torch.manual_seed(1)
    layer = GroupConv(5, 3).double()
    x = torch.randn(2, 10, 5, 60, dtype=torch.float64)
    perm = left_translation_permutation(h)
    assert torch.allclose(layer(x[..., perm]), layer(x)[..., perm], atol=1e-12)


def test_kernel_points_and_gradients():
    k = icosahedron_kernel_points(0.2)
    assert k.shape == (13, 3) and torch.allclose(k[1:].norm(dim=1), torch.full((12,), 0.2, dtype=k.dtype))
    layer = GroupLiftingPointConv(3, 4, radius=0.2)
    xyz, feats = torch.rand(1, 64, 3), torch.rand(1, 64, 3)
    _lift(layer, xyz, feats).sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in layer.parameters())


def test_group_conv_gradient_through_the_permutation_gather_matches_autograd():
    torch.manual_seed(2)
    layer = GroupConv(3, 2).double()
    x = torch.randn(1, 4, 3, 60, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: layer(t), (x,))
    reference = torch.einsum("bncgm,mco->bnog", x[..., layer.slots], layer.weight) + layer.bias[:, None]
    assert torch.allclose(layer(x), reference, atol=1e-12)


def test_lifting_conv_equals_the_brute_force_sum_over_all_rotated_kernels(cloud):
    """The 13-point shortcut (the kernel set is closed under the group) gives KPConv's sum over
    all 60 x 13 rotated kernel points exactly."""
    torch.manual_seed(0)
    layer = GroupLiftingPointConv(4, 6, radius=0.25).double()
    xyz, feats = cloud
    centres = xyz[:, :16]
    idx, mask = ball_query(centres, xyz, radius=0.3, k=12)
    rel = torch.gather(xyz, 1, idx.reshape(2, -1, 1).expand(-1, -1, 3)).view(2, 16, 12, 3) - centres.unsqueeze(2)
    nb = torch.gather(feats, 1, idx.reshape(2, -1, 1).expand(-1, -1, 4)).view(2, 16, 12, 4)
    kernels = torch.einsum("gij,pj->gpi", R, icosahedron_kernel_points(0.25))  # (60, 13, 3)
    d = ((rel[:, :, :, None, None] - kernels).pow(2).sum(-1) + 1e-12).sqrt()  # (B, M, k, G, P), the layer's guard
    corr = torch.relu(1 - d / layer.sigma) * mask[..., None, None]
    brute = torch.einsum("bmkgp,bmkc,pco->bmog", corr, nb, layer.weight) + layer.bias[:, None]
    assert torch.allclose(layer(xyz, feats, centres, idx, mask), brute, atol=1e-10)
