"""Pose/scale hypothesis heads: quaternion conversion, identity initialisation, exact
left-translation equivariance, padding masks, gradients, shapes and dtypes."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from selfsrpe.geometry.rotation_group import icosahedral_group
from selfsrpe.geometry.transforms import quaternion_to_matrix
from selfsrpe.model.group_layers import left_translation_permutation
from selfsrpe.model.pose_heads import PoseHypotheses, PoseHypothesisHead, ScaleHypothesisHead

G = 60
R = torch.as_tensor(icosahedral_group().rotations.copy(), dtype=torch.float64)


def _heads(dtype=torch.float64, perturb=True, seed=0):
    """A pose and a scale head; ``perturb`` randomises the specially initialised last layers so the
    quaternion residuals (and scales) differ between elements and the tests are not trivial."""
    torch.manual_seed(seed)
    pose, scale = PoseHypothesisHead(5, 8).to(dtype), ScaleHypothesisHead(4, 8, 6).to(dtype)
    if perturb:
        with torch.no_grad():
            pose.decoder[-1].weight.normal_()
            pose.decoder[-1].bias.normal_()
            scale.decoder[-1].weight.normal_()
    return pose, scale


def _inputs(dtype=torch.float64, B=2, M=9, seed=1):
    g = torch.Generator().manual_seed(seed)
    feats = torch.randn(B, M, 5, G, generator=g, dtype=dtype)
    inv = torch.randn(B, M, 4, generator=g, dtype=dtype)
    mask = torch.ones(B, M, dtype=torch.bool)
    mask[1, 6:] = False  # the second instance has only 6 points
    centroid = torch.randn(B, 3, generator=g, dtype=dtype)
    extent = torch.rand(B, generator=g, dtype=dtype) + 0.1
    return feats, inv, mask, centroid, extent


def _run(pose, scale, feats, inv, mask, centroid, extent):
    hyp = pose(feats, mask, centroid, extent)
    return hyp, scale(inv, mask, hyp.pose_features, extent)


def test_quaternion_to_matrix_matches_scipy_and_is_a_rotation():
    q = torch.randn(200, 4, dtype=torch.float64) * 3.0  # unnormalised on purpose
    M = quaternion_to_matrix(q)
    eye = torch.eye(3, dtype=torch.float64).expand(200, 3, 3)
    assert torch.allclose(M @ M.transpose(-1, -2), eye, atol=1e-12)
    assert torch.allclose(torch.linalg.det(M), torch.ones(200, dtype=torch.float64), atol=1e-12)
    ref = Rotation.from_quat(q[:, [1, 2, 3, 0]].numpy()).as_matrix()  # scipy is (x, y, z, w)
    np.testing.assert_allclose(M.numpy(), ref, atol=1e-12)
    assert torch.allclose(quaternion_to_matrix(-q), M, atol=1e-12)
    assert quaternion_to_matrix(torch.randn(2, 3, 4)).shape == (2, 3, 3, 3)


def test_identity_initialisation_starts_at_the_group_elements():
    pose, _ = _heads(perturb=False)
    feats, _, mask, centroid, extent = _inputs()
    hyp = pose(feats, mask, centroid, extent)
    assert torch.equal(hyp.rotations, R.expand(2, G, 3, 3))
    dt = pose.decoder(hyp.pose_features.transpose(1, 2))[..., 4:]  # (B, G, 3) raw offsets
    assert dt.abs().min() > 0  # the check below is not trivially 0 == 0
    expected = centroid[:, None] + extent[:, None, None] * torch.einsum("gij,bgj->bgi", R, dt)
    assert torch.allclose(hyp.translations, expected, atol=1e-12)


def test_initial_scales_are_about_twice_the_extent():
    pose, scale = _heads(perturb=False)
    feats, inv, mask, centroid, extent = _inputs()
    _, s = _run(pose, scale, feats, inv, mask, centroid, extent)
    assert torch.allclose(s / extent[:, None], torch.full_like(s, 2.0), atol=0.1)


@pytest.mark.parametrize("h", [1, 17, 42, 59])
def test_left_translation_equivariance_of_rotations_translations_and_scales(h):
    pose, scale = _heads()
    feats, inv, mask, centroid, extent = _inputs()
    perm = left_translation_permutation(h)
    assert torch.equal(perm, torch.as_tensor(icosahedral_group().table[icosahedral_group().inverse[h]].copy()))
    hyp, s = _run(pose, scale, feats, inv, mask, centroid, extent)
    # Rotated input: group axis left-translated, invariant features unchanged, centroid moved
    # (rotation about an arbitrary point), extent unchanged.
    new_centroid = centroid @ R[h].T + torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64)
    hyp_r, s_r = _run(pose, scale, feats[..., perm], inv, mask, new_centroid, extent)

    assert torch.allclose(hyp_r.rotations, R[h] @ hyp.rotations[:, perm], atol=1e-10)
    rel, rel_r = hyp.translations - centroid[:, None], hyp_r.translations - new_centroid[:, None]
    assert torch.allclose(rel_r, torch.einsum("ij,bgj->bgi", R[h], rel[:, perm]), atol=1e-10)
    assert torch.allclose(s_r, s[:, perm], atol=1e-10)
    assert torch.allclose(hyp_r.pose_features, hyp.pose_features[..., perm], atol=1e-10)
    # Non-trivial: without R_h, or without the permutation, the relations do not hold.
    assert not torch.allclose(hyp_r.rotations, hyp.rotations[:, perm], atol=1e-3)
    assert not torch.allclose(hyp_r.rotations, R[h] @ hyp.rotations, atol=1e-3)
    assert not torch.allclose(rel_r, rel[:, perm], atol=1e-3)
    assert not torch.allclose(s_r, s, atol=1e-6)


def test_masked_points_do_not_affect_the_output():
    pose, scale = _heads()
    feats, inv, mask, centroid, extent = _inputs()
    hyp, s = _run(pose, scale, feats, inv, mask, centroid, extent)
    feats2, inv2 = feats.clone(), inv.clone()
    feats2[1, 6:] = 100.0 * torch.randn_like(feats2[1, 6:]).abs()  # would dominate any max-pool
    inv2[1, 6:] = 100.0 * torch.randn_like(inv2[1, 6:]).abs()
    hyp2, s2 = _run(pose, scale, feats2, inv2, mask, centroid, extent)
    assert torch.equal(hyp2.rotations, hyp.rotations) and torch.equal(hyp2.translations, hyp.translations)
    assert torch.equal(s2, s)
    # ... while the same change on valid points does change it (the test can fail).
    hyp3, s3 = _run(pose, scale, feats2, inv2, torch.ones_like(mask), centroid, extent)
    assert not torch.allclose(hyp3.rotations[1], hyp.rotations[1]) and not torch.allclose(s3[1], s[1])


def test_padded_instance_matches_the_instance_alone():
    pose, scale = _heads()
    feats, inv, mask, centroid, extent = _inputs()
    hyp, s = _run(pose, scale, feats, inv, mask, centroid, extent)
    alone, s_alone = _run(pose, scale, feats[1:, :6], inv[1:, :6], mask[1:, :6], centroid[1:], extent[1:])
    assert torch.allclose(hyp.rotations[1:], alone.rotations, atol=1e-12)
    assert torch.allclose(hyp.translations[1:], alone.translations, atol=1e-12)
    assert torch.allclose(s[1:], s_alone, atol=1e-12)


def test_an_instance_without_valid_points_stays_finite():
    pose, scale = _heads()
    feats, inv, mask, centroid, extent = _inputs()
    mask[0] = False
    hyp, s = _run(pose, scale, feats, inv, mask, centroid, extent)
    assert torch.isfinite(hyp.rotations).all() and torch.isfinite(hyp.translations).all()
    assert torch.isfinite(s).all()


def test_gradients_reach_every_parameter():
    pose, scale = _heads()
    feats, inv, mask, centroid, extent = _inputs()
    hyp, s = _run(pose, scale, feats, inv, mask, centroid, extent)
    (hyp.rotations.sum() + hyp.translations.sum() + s.sum()).backward()
    for name, p in list(pose.named_parameters()) + list(scale.named_parameters()):
        assert p.grad is not None and p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_shapes_dtypes_and_positivity(dtype):
    pose, scale = _heads(dtype=dtype)
    feats, inv, mask, centroid, extent = _inputs(dtype=dtype, B=3, M=7)
    hyp, s = _run(pose, scale, feats, inv, mask, centroid, extent)
    assert isinstance(hyp, PoseHypotheses)
    assert hyp.rotations.shape == (3, G, 3, 3) and hyp.translations.shape == (3, G, 3)
    assert hyp.pose_features.shape == (3, 8, G) and s.shape == (3, G)
    for t in (hyp.rotations, hyp.translations, hyp.pose_features, s):
        assert t.dtype == dtype
    assert (s > 0).all()
    eye = torch.eye(3, dtype=dtype).expand_as(hyp.rotations)
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    assert torch.allclose(hyp.rotations @ hyp.rotations.transpose(-1, -2), eye, atol=tol)
    assert torch.allclose(torch.linalg.det(hyp.rotations), torch.ones(3, G, dtype=dtype), atol=tol)
