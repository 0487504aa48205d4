"""Schedule and samplers, checked with an exact ε-oracle for a known target shape."""

import pytest
import torch

from selfsrpe.diffusion.sampler import ddim_timesteps, ddpm_step, initial_points, sample_ddim, sample_ddpm
from selfsrpe.diffusion.schedule import ScheduleConfig, VarianceSchedule


@pytest.fixture
def schedule():
    return VarianceSchedule(ScheduleConfig())


def test_paper_schedule_does_not_reach_pure_noise(schedule):
    assert schedule.betas[1].item() == pytest.approx(1e-4) and schedule.betas[-1].item() == pytest.approx(0.05)
    assert 0.07 < schedule.alpha_bars[-1].item() < 0.09
    assert schedule.posterior_variance[1].item() == 0.0


def test_q_sample_statistics(schedule):
    g = torch.Generator().manual_seed(0)
    x0 = torch.ones(4, 20000, 3)
    t = torch.tensor([1, 30, 70, 100])
    xt = schedule.q_sample(x0, t, torch.randn(x0.shape, generator=g))
    ab = schedule.alpha_bars[t]
    assert torch.allclose(xt.mean(dim=(1, 2)), ab.sqrt(), atol=0.01)
    assert torch.allclose(xt.std(dim=(1, 2)), (1 - ab).sqrt(), atol=0.01)


def _oracle(schedule, target):
    """The exact ε for points whose clean value is ``target``."""
    def eps_fn(x_t, t):
        ab = schedule.alpha_bars[t].view(-1, 1, 1)
        return (x_t - ab.sqrt() * target) / (1 - ab).sqrt()
    return eps_fn


@pytest.mark.parametrize("start", ["prior", "noise"])
def test_full_sampler_recovers_the_target_with_an_exact_eps(schedule, start):
    g = torch.Generator().manual_seed(1)
    target = torch.rand(2, 256, 3, generator=g) - 0.5
    prior = torch.rand(2, 512, 3, generator=g) - 0.5
    x_T = initial_points(schedule, prior, 256, start, g)
    x0 = sample_ddpm(schedule, _oracle(schedule, target), x_T, g)
    assert torch.allclose(x0, target, atol=1e-3)


def test_fast_sampler_recovers_the_target_in_few_steps(schedule):
    g = torch.Generator().manual_seed(2)
    target = torch.rand(3, 128, 3, generator=g) - 0.5
    x_T = initial_points(schedule, torch.rand(3, 256, 3, generator=g), 128, "prior", g)
    x0 = sample_ddim(schedule, _oracle(schedule, target), x_T, fast_steps=5)
    assert torch.allclose(x0, target, atol=1e-4)
    ts = ddim_timesteps(100, 5)
    assert len(ts) == 5 and ts[0] == 100 and ts[-1] == 1 and all(a > b for a, b in zip(ts, ts[1:]))


def test_one_step_keeps_the_prior_untouched(schedule):
    g = torch.Generator().manual_seed(3)
    prior = torch.rand(1, 64, 3, generator=g)
    before = prior.clone()
    x_T = initial_points(schedule, prior, 32, "prior", g)
    x = ddpm_step(schedule, lambda x, t: torch.zeros_like(x), x_T, schedule.num_steps, g)
    assert x.shape == (1, 32, 3) and torch.equal(prior, before)


def test_bad_arguments_are_named(schedule):
    with pytest.raises(ValueError, match="fast_steps"):
        ddim_timesteps(100, 0)
    with pytest.raises(ValueError, match="start"):
        initial_points(schedule, torch.zeros(1, 4, 3), 4, "zeros", torch.Generator())
    with pytest.raises(ValueError, match="beta"):
        VarianceSchedule(ScheduleConfig(beta_start=0.1, beta_end=0.01))


def test_no_sampler_falls_back_to_the_global_generator(schedule):
    """Every draw needs an explicit torch.Generator: None is an error naming the caller, and the
    global generator's state is left alone."""
    prior = torch.rand(2, 16, 3, generator=torch.Generator().manual_seed(0))
    x = initial_points(schedule, prior, 8, "prior", torch.Generator().manual_seed(1))
    eps = lambda x, t: torch.zeros_like(x)  # noqa: E731
    state = torch.random.get_rng_state()
    for call, name in ((lambda: initial_points(schedule, prior, 8, "prior", None), "initial_points"),
                       (lambda: ddpm_step(schedule, eps, x, 5, None), "ddpm_step"),
                       (lambda: sample_ddpm(schedule, eps, x, None), "sample_ddpm"),
                       (lambda: sample_ddim(schedule, eps, x, 5, eta=0.5), "sample_ddim"),
                       (lambda: schedule.sample_timesteps(4, None), "sample_timesteps")):
        with pytest.raises(ValueError, match=name):
            call()
    with pytest.raises(TypeError):
        initial_points(schedule, prior, 8, "prior")  # the argument is required
    assert torch.equal(torch.random.get_rng_state(), state)
    # Deterministic DDIM (eta = 0) draws nothing and needs no generator.
    assert torch.equal(sample_ddim(schedule, eps, x, 5), sample_ddim(schedule, eps, x, 5))
