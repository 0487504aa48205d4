"""The deformation shape space (``denoiser.shape_space: deformation``): what is diffused is each
point's scaled offset from its anchor on the prior; sampling starts from "no deformation"."""

import dataclasses

import pytest
import torch

from selfsrpe.diffusion.shape_space import ShapeSpace
from selfsrpe.model.config import ConfigError, DenoiserConfig
from selfsrpe.model.network import SelfSRPE
from selfsrpe.training.objectives import diffusion_loss

from model_fixtures import TINY

DEFORMING = dataclasses.replace(TINY, denoiser=dataclasses.replace(TINY.denoiser, shape_space="deformation",
                                                                     deformation_scale=0.05))


def _shapes(seed=0, k=2, m=TINY.shape_points, nr=TINY.prior_points):
    g = torch.Generator().manual_seed(seed)
    priors = torch.rand(k, nr, 3, generator=g) - 0.5
    x0 = priors[:, torch.randint(nr, (m,), generator=g)] * torch.tensor([1.1, 0.9, 1.0])
    return x0, priors


def test_positions_space_is_the_identity_and_has_no_anchors():
    space = ShapeSpace("positions", 0.05)
    x0, priors = _shapes()
    assert space.target_anchors(x0, priors) is None and space.sample_anchors(priors, 8) is None
    assert torch.equal(space.to_z(x0, None), x0) and torch.equal(space.to_x(x0, None), x0)


def test_deformation_space_round_trips_and_anchors_on_the_nearest_prior_point():
    space = ShapeSpace("deformation", 0.05)
    x0, priors = _shapes()
    anchors = space.target_anchors(x0, priors)
    nearest = ((x0[:, :, None] - priors[:, None]) ** 2).sum(-1).argmin(-1)
    torch.testing.assert_close(anchors, torch.gather(priors, 1, nearest[..., None].expand(-1, -1, 3)))
    z = space.to_z(x0, anchors)
    torch.testing.assert_close(z, (x0 - anchors) / 0.05)
    torch.testing.assert_close(space.to_x(z, anchors), x0)
    assert torch.equal(space.sample_anchors(priors, 5), priors[:, :5])
    assert space.sample_anchors(priors, 2 * priors.shape[1] + 1).shape == (2, 2 * priors.shape[1] + 1, 3)


def test_carry_moves_the_dense_prior_by_the_sampled_deformation():
    space = ShapeSpace("deformation", 0.05)
    _, priors = _shapes()
    anchors, dense = priors[:, :16], priors
    assert torch.equal(space.carry(anchors, anchors, dense), dense)  # no deformation: the prior itself
    shift = torch.tensor([0.01, -0.02, 0.03])
    torch.testing.assert_close(space.carry(anchors + shift, anchors, dense), dense + shift)
    # an anchor point of the dense prior takes its own anchor's deformation
    moved = anchors + torch.randn(anchors.shape, generator=torch.Generator().manual_seed(0)) * 0.01
    torch.testing.assert_close(space.carry(moved, anchors, dense)[:, :16], moved, atol=1e-4, rtol=0)


def test_the_ideal_network_for_undeformed_shapes_samples_the_prior_itself():
    """For shapes equal to their prior, the exact noise is z_t / sqrt(1 - alpha_bar_t): both samplers
    must then return the anchors (the prior's points) exactly, which checks the start and the maps."""
    model = SelfSRPE(DEFORMING).eval()
    _, priors = _shapes()
    schedule = model.schedule

    def ideal(x, t, anchors):
        z = model.shape_space.to_z(x, anchors)
        return z / (1 - schedule.alpha_bars[t]).sqrt().view(-1, 1, 1)

    for sampler in ("fast", "full"):
        shapes = model.sample_shapes(ideal, priors, sampler, generator=torch.Generator().manual_seed(0))
        torch.testing.assert_close(shapes, priors[:, :TINY.shape_points], atol=1e-5, rtol=0)


def test_the_deforming_denoiser_reads_the_scaled_offset_and_needs_anchors():
    torch.manual_seed(0)
    model = SelfSRPE(DEFORMING).eval()
    x0, priors = _shapes()
    anchors = model.shape_space.target_anchors(x0, priors)
    inputs = model.denoiser.point_inputs(x0, priors, anchors)
    assert inputs.shape == (2, TINY.shape_points, 6)
    torch.testing.assert_close(inputs[..., 3:], (x0 - anchors) / 0.05)
    t = torch.tensor([3, 71])
    with pytest.raises(ValueError, match="anchor"):
        model.epsilon(x0, t, priors)
    with pytest.raises(ValueError, match="diffuses positions"):
        SelfSRPE(TINY).epsilon(x0, t, priors, anchors=anchors)
    before = model.epsilon(x0, t, priors, anchors=anchors)
    model.start_refinement()
    latent = torch.randn(2, TINY.encoder.latent_channels)
    assert torch.equal(model.epsilon(x0, t, priors, latent, anchors), before)  # zero convolutions
    shapes = model.reconstruct(priors, latent, "fast", generator=torch.Generator().manual_seed(1))
    assert shapes.shape == (2, TINY.shape_points, 3) and torch.isfinite(shapes).all()


def test_a_few_steps_of_the_deformation_loss_lower_it():
    torch.manual_seed(0)
    model = SelfSRPE(DEFORMING)
    x0, priors = _shapes(k=4)
    g = torch.Generator().manual_seed(0)
    t = model.schedule.sample_timesteps(4, g)
    noise = torch.randn(x0.shape, generator=g)
    optimiser = torch.optim.Adam(model.denoiser.parameters(), lr=3e-3)
    losses = []
    for _ in range(30):
        loss = diffusion_loss(model, x0, priors, None, t, noise).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
    assert losses[-1] < 0.9 * losses[0], losses  # fixed batch: the network fits it


def test_shape_space_config_is_checked():
    with pytest.raises(ConfigError, match="shape_space"):
        DenoiserConfig(shape_space="offsets")
    with pytest.raises(ConfigError, match="deformation_scale"):
        DenoiserConfig(shape_space="deformation", deformation_scale=0.0)
    assert DenoiserConfig().shape_space == "positions"  # the paper's written form; old checkpoints load
