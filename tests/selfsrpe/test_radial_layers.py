"""The SE(3) block's invariant layers: the scale-invariant graph layer ignores input scaling; both
layers ignore rotations and translations; radial kernels sit on the ball's surface."""

import pytest
import torch

from selfsrpe.geometry.rotation_group import icosahedral_group
from selfsrpe.model.point_ops import gather_points, knn
from selfsrpe.model.radial_layers import RadialKernelPointConv, ScaleInvariantGraphConv, radial_kernels

R = torch.as_tensor(icosahedral_group().rotations.copy(), dtype=torch.float64)
RADIUS, K = 0.3, 6


def _ball(xyz, feats, radius=RADIUS):
    centres = xyz[:, :10]
    idx, sq = knn(centres, xyz, 12)
    mask = sq <= radius * radius
    return centres, feats[:, :10], gather_points(xyz, idx), gather_points(feats, idx), mask


@pytest.fixture
def cloud():
    g = torch.Generator().manual_seed(3)
    return (torch.rand(2, 80, 3, generator=g, dtype=torch.float64) - 0.5,
            torch.randn(2, 80, 7, generator=g, dtype=torch.float64))


def _graph_output(layer, xyz, feats, radius=RADIUS):
    centres, cf, nx, nf, mask = _ball(xyz, feats, radius)
    return layer(centres, cf, radial_kernels(centres, cf, nx, nf, mask, K, radius))


def test_radial_kernels_lie_on_the_sphere_with_one_at_the_centre(cloud):
    centres, cf, nx, nf, mask = _ball(*cloud)
    kern = radial_kernels(centres, cf, nx, nf, mask, K, RADIUS)
    assert kern.offsets.shape[2] == K and torch.equal(kern.offsets[:, :, 0], torch.zeros_like(kern.offsets[:, :, 0]))
    radii = kern.offsets[:, :, 1:].norm(dim=-1)
    assert torch.allclose(radii[kern.mask], torch.full_like(radii[kern.mask], RADIUS))
    assert (radii[~kern.mask] == 0).all()
    # The radial points are the feature-nearest neighbours: no other neighbour is closer in feature space.
    fd = (nf - cf.unsqueeze(2)).norm(dim=-1)
    chosen = (kern.features - cf.unsqueeze(2)).norm(dim=-1).masked_fill(~kern.mask, 0).amax(-1)
    usable = mask & ((nx - centres.unsqueeze(2)).norm(dim=-1) > 1e-9)
    outside = fd.masked_fill(~usable, float("inf"))
    for b in range(2):
        for m in range(10):
            if kern.mask[b, m].all():
                rest = sorted(outside[b, m].tolist())[K - 1:]
                assert all(chosen[b, m] <= v + 1e-12 for v in rest)


@pytest.mark.parametrize("s", [0.05, 3.0, 40.0])
def test_scale_invariant_graph_layer_ignores_input_scaling(cloud, s):
    torch.manual_seed(0)
    layer = ScaleInvariantGraphConv(7, 5).double()
    xyz, feats = cloud
    ref = _graph_output(layer, xyz, feats)
    assert torch.allclose(_graph_output(layer, xyz * s, feats, RADIUS * s), ref, atol=1e-10)
    # Same graph, coordinates of the kernel sources scaled about each centre: still unchanged.
    centres, cf, nx, nf, mask = _ball(xyz, feats)
    kern = radial_kernels(centres, cf, nx, nf, mask, K, RADIUS)
    stretched = centres.unsqueeze(2) + s * (kern.source_xyz - centres.unsqueeze(2))
    kern.source_xyz = stretched
    assert torch.allclose(layer(centres, cf, kern), ref, atol=1e-10)


def test_radial_conv_is_not_scale_invariant_but_the_graph_layer_is(cloud):
    """Guards the test above: a distance-based layer does change when only the geometry is scaled."""
    torch.manual_seed(0)
    conv = RadialKernelPointConv(7, 5, K, RADIUS).double()
    xyz, feats = cloud
    outs = []
    for s in (1.0, 0.7):
        centres, cf, nx, nf, mask = _ball(xyz * s, feats)  # same radius: the ball now holds other points
        outs.append(conv(centres, nx, nf, mask, radial_kernels(centres, cf, nx, nf, mask, K, RADIUS)))
    assert not torch.allclose(outs[0], outs[1], atol=1e-3)


@pytest.mark.parametrize("h", [3, 44])
def test_both_layers_ignore_rotation_and_translation(cloud, h):
    torch.manual_seed(0)
    conv = RadialKernelPointConv(7, 5, K, RADIUS).double()
    graph = ScaleInvariantGraphConv(7, 5).double()
    xyz, feats = cloud

    def run(points):
        centres, cf, nx, nf, mask = _ball(points, feats)
        kern = radial_kernels(centres, cf, nx, nf, mask, K, RADIUS)
        return conv(centres, nx, nf, mask, kern), graph(centres, cf, kern)

    moved = xyz @ R[h].T + torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    for a, b in zip(run(xyz), run(moved)):
        assert torch.allclose(a, b, atol=1e-10)


def test_layers_pass_gradients_to_every_parameter(cloud):
    conv = RadialKernelPointConv(7, 5, K, RADIUS).double()
    graph = ScaleInvariantGraphConv(7, 5).double()
    xyz, feats = cloud
    centres, cf, nx, nf, mask = _ball(xyz, feats)
    kern = radial_kernels(centres, cf, nx, nf, mask, K, RADIUS)
    (conv(centres, nx, nf, mask, kern).sum() + graph(centres, cf, kern).sum()).backward()
    for name, p in list(conv.named_parameters()) + list(graph.named_parameters()):
        assert p.grad is not None and p.grad.abs().sum() > 0, name
