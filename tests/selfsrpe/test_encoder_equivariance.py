"""The properties the paper claims for the pyramid, checked exactly (float64):
rotating the input by a group element permutes the group axis of every F^(l) by left translation
(and rotates the pose hypotheses); translating it changes no feature; padding is inert."""

import dataclasses

import pytest
import torch

from selfsrpe.data.batching import InstanceBatch
from selfsrpe.geometry.rotation_group import icosahedral_group
from selfsrpe.model.group_layers import left_translation_permutation
from selfsrpe.model.network import SelfSRPE

from model_fixtures import random_batch, tiny

R = torch.as_tensor(icosahedral_group().rotations.copy(), dtype=torch.float64)
ATOL = 1e-8


def _model(**ablation):
    torch.manual_seed(0)
    return SelfSRPE(tiny(**ablation)).double().eval()


def _rotated(batch: InstanceBatch, h: int) -> InstanceBatch:
    return InstanceBatch(batch.points @ R[h].T, batch.normals @ R[h].T, batch.mask, batch.priors)


def _run(model, batch):
    with torch.no_grad():
        encoded, centroid, extent = model.encode(batch)
        return encoded, model.hypotheses(encoded, centroid, extent)


@pytest.mark.parametrize("h,ablation", [
    (5, {}), (23, {}), (47, {}),
    (11, {"sampling": "fps"}), (11, {"sampling": "uniform"}),
    (31, {"group_layer": False}), (31, {"radial_kernel_layer": False}),
    (31, {"scale_invariant_layer": False}), (31, {"seed_points": False}),
])
def test_group_rotation_permutes_the_group_axis_of_every_stage(h, ablation):
    model = _model(**ablation)
    batch = random_batch()
    base, base_hyp = _run(model, batch)
    rot, rot_hyp = _run(model, _rotated(batch, h))
    perm = left_translation_permutation(h)
    for a, b in zip(base.stages, rot.stages):
        assert torch.equal(a.kept, b.kept), "sampling must pick the same points"
        assert torch.allclose(b.xyz, a.xyz @ R[h].T, atol=ATOL)
        assert torch.allclose(b.features, a.features, atol=ATOL), "F_l must be rotation invariant"
        assert torch.allclose(b.prior_features, a.prior_features, atol=ATOL)
        assert torch.allclose(b.group_features, a.group_features[..., perm], atol=ATOL)
        assert not torch.allclose(b.group_features, a.group_features, atol=1e-4), "permutation must be non-trivial"
        if a.seeds is not None:
            assert torch.allclose(b.seeds, a.seeds @ R[h].T, atol=ATOL)
    # Hypothesis g of the rotated input is R_h times hypothesis perm[g] of the original.
    assert torch.allclose(rot_hyp.rotations, R[h] @ base_hyp.rotations[:, perm], atol=ATOL)
    centroid = batch.points.mean(1)
    offsets = base_hyp.translations[:, perm] - centroid[:, None]
    assert torch.allclose(rot_hyp.translations, offsets @ R[h].T + (centroid @ R[h].T)[:, None], atol=ATOL)
    assert torch.allclose(rot_hyp.scales, base_hyp.scales[:, perm], atol=ATOL)


def test_without_the_se3_block_group_features_carry_no_rotation_structure():
    model = _model(se3_block=False)
    encoded, hyp = _run(model, random_batch())
    g = encoded.stages[-1].group_features
    assert torch.equal(g, g[..., :1].expand_as(g))  # the same features for every element
    assert torch.isfinite(hyp.rotations).all()


def test_translation_changes_no_feature():
    model = _model()
    batch = random_batch()
    moved = InstanceBatch(batch.points + torch.tensor([0.3, -1.2, 2.5], dtype=torch.float64), batch.normals,
                          batch.mask, batch.priors)
    a, hyp_a = _run(model, batch)
    b, hyp_b = _run(model, moved)
    for sa, sb in zip(a.stages, b.stages):
        assert torch.allclose(sa.features, sb.features, atol=ATOL)
        assert torch.allclose(sa.group_features, sb.group_features, atol=ATOL)
    assert torch.allclose(hyp_a.rotations, hyp_b.rotations, atol=ATOL)
    assert torch.allclose(hyp_b.translations - hyp_a.translations,
                          torch.tensor([0.3, -1.2, 2.5], dtype=torch.float64).expand_as(hyp_a.translations), atol=ATOL)


def test_one_batched_pass_equals_per_instance_passes_and_padding_is_inert():
    model = _model()
    batch = random_batch(valid=[64, 40])
    alone = InstanceBatch(batch.points[:1], batch.normals[:1], batch.mask[:1], batch.priors[:1])
    both, hyp_both = _run(model, batch)
    one, hyp_one = _run(model, alone)
    assert torch.allclose(both.stages[-1].group_features[:1], one.stages[-1].group_features, atol=ATOL)
    assert torch.allclose(hyp_both.rotations[:1], hyp_one.rotations, atol=ATOL)
    # Garbage in the padded slots of instance 1 must not change its outputs.
    points = batch.points.clone()
    points[1, 40:] = 1e3
    garbage = InstanceBatch(points, batch.normals, batch.mask, batch.priors)
    again, hyp_again = _run(model, garbage)
    last, last_again = both.stages[-1], again.stages[-1]
    valid = last.mask[1]
    assert torch.allclose(last_again.features[1][valid], last.features[1][valid], atol=ATOL)
    assert torch.allclose(hyp_again.translations[1], hyp_both.translations[1], atol=ATOL)
    assert torch.allclose(hyp_again.scales[1], hyp_both.scales[1], atol=ATOL)


def test_an_instance_without_points_is_named():
    batch = random_batch()
    mask = batch.mask.clone()
    mask[1] = False
    with pytest.raises(ValueError, match=r"instances \[1\]"):
        InstanceBatch(batch.points, batch.normals, mask, batch.priors)


def test_colour_is_an_optional_invariant_input():
    torch.manual_seed(0)
    config = dataclasses.replace(tiny(), encoder=dataclasses.replace(tiny().encoder, colour_channels=3))
    model = SelfSRPE(config).double().eval()
    batch = random_batch()
    colours = torch.rand(2, 64, 3, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    coloured = InstanceBatch(batch.points, batch.normals, batch.mask, batch.priors, colours)
    a, _ = _run(model, coloured)
    b, _ = _run(model, InstanceBatch(batch.points, batch.normals, batch.mask, batch.priors, colours.flip(-1)))
    assert not torch.allclose(a.stages[-1].features, b.stages[-1].features, atol=1e-4)  # colour is used
    rotated = _rotated(batch, 9)
    r, _ = _run(model, InstanceBatch(rotated.points, rotated.normals, batch.mask, batch.priors, colours))
    assert torch.allclose(r.stages[-1].group_features, a.stages[-1].group_features[..., left_translation_permutation(9)],
                          atol=ATOL)
    with pytest.raises(ValueError, match="expects 3 colour channels, got none"):
        _run(model, batch)
    with pytest.raises(ValueError, match="expects 0 colour channels, got 3"):
        _run(_model(), coloured)
