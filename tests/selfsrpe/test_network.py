"""The whole network: ControlNet-style refinement starts exactly at the pretrained model, every
parameter learns, the samplers leave the prior untouched, every ablation runs, configs load."""

import dataclasses

import pytest
import torch

from selfsrpe.data.batching import InstanceBatch
from selfsrpe.diffusion.sampler import ddpm_step, initial_points
from selfsrpe.model.config import ConfigError, load_model_config
from selfsrpe.model.denoiser import sinusoidal_embedding
from selfsrpe.model.hypotheses import chamfer_squared, pose_shapes
from selfsrpe.model.network import SelfSRPE

from model_fixtures import TINY, random_batch, tiny


def _inputs(seed=0, k=2):
    g = torch.Generator().manual_seed(seed)
    x_t = torch.randn(k, TINY.shape_points, 3, generator=g) * 0.3
    priors = torch.rand(k, TINY.prior_points, 3, generator=g) - 0.5
    return x_t, priors, torch.tensor([3, 71])[:k]


@pytest.mark.parametrize("ablation", [{}, {"trainable_copy": False}])
def test_refined_model_equals_the_pretrained_one_at_initialisation(ablation):
    torch.manual_seed(0)
    model = SelfSRPE(tiny(**ablation)).eval()
    x_t, priors, t = _inputs()
    latent = torch.randn(2, TINY.encoder.latent_channels)
    before = model.epsilon(x_t, t, priors)
    model.start_refinement()
    assert model.phase == "refine"
    assert torch.equal(model.epsilon(x_t, t, priors, latent), before)
    with pytest.raises(ValueError, match="pass the latent"):
        model.epsilon(x_t, t, priors)


def test_without_zero_convolution_the_refined_model_starts_elsewhere():
    torch.manual_seed(0)
    model = SelfSRPE(tiny(zero_convolution=False)).eval()
    x_t, priors, t = _inputs()
    before = model.epsilon(x_t, t, priors)
    model.start_refinement()
    assert not torch.allclose(model.epsilon(x_t, t, priors, torch.randn(2, TINY.encoder.latent_channels)), before)


def test_refinement_locks_the_base_and_trains_a_copy():
    model = SelfSRPE(TINY)
    model.start_refinement()
    assert not any(p.requires_grad for p in model.denoiser.parameters())
    assert all(p.requires_grad for p in model.refined.copy.parameters())
    base = dict(model.denoiser.down.named_parameters())
    for name, p in model.refined.copy.named_parameters():
        assert torch.equal(p, base[name]) and p.data_ptr() != base[name].data_ptr()
    with pytest.raises(RuntimeError, match="already"):
        model.start_refinement()


def _unused_before_refining(model) -> set[str]:
    """Parameters that nothing reads before refinement: the latent, and the prior features that
    the last stage updates (the next stage would read them; there is none)."""
    last = f"encoder.stages.{len(TINY.encoder.radii) - 1}."
    return {n for n, _ in model.named_parameters() if n.startswith("latent.") or any(
        n.startswith(last + part) for part in ("block.seed_", "attention.", "prior_norm.", "prior_ff."))}


def _training_loss(model, batch, latent_used):
    g = torch.Generator().manual_seed(0)
    encoded, centroid, extent = model.encode(batch, g)
    hyp = model.hypotheses(encoded, centroid, extent)
    latent = model.latent_code(encoded) if latent_used else None
    t = model.schedule.sample_timesteps(batch.priors.shape[0], g)
    noise = torch.randn(batch.priors.shape[0], TINY.shape_points, 3, generator=g)
    x0 = batch.priors[:, :TINY.shape_points]
    eps = model.epsilon(model.schedule.q_sample(x0, t, noise), t, batch.priors, latent)
    posed = pose_shapes(x0[:, :16], hyp.rotations, hyp.translations, hyp.scales)
    return (eps - noise).pow(2).mean() + chamfer_squared(posed, batch.points, batch.mask).min(1).values.mean()


def test_gradients_reach_every_parameter_in_both_phases():
    torch.manual_seed(0)
    model = SelfSRPE(TINY)
    batch = random_batch(dtype=torch.float32, valid=[64, 50])
    _training_loss(model, batch, latent_used=False).backward()
    missing = {n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0}
    unused = _unused_before_refining(model)
    assert missing == unused, sorted(missing ^ unused)
    model.zero_grad(set_to_none=True)
    model.start_refinement()
    with torch.no_grad():  # zero convolutions block gradients upstream until they move: move them
        for name, p in model.refined.named_parameters():
            if "latent_in" in name or "residual_out" in name:
                p.normal_(0.0, 0.1)
    _training_loss(model, batch, latent_used=True).backward()
    trainable = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    assert {n.split(".")[0] for n, _ in trainable} == {"encoder", "pose_head", "scale_head", "latent", "refined"}
    missing = [n for n, p in trainable if p.grad is None or not p.grad.abs().sum() > 0]
    assert missing == [], missing


@pytest.mark.parametrize("ablation", [
    {"radial_kernel_layer": False}, {"scale_invariant_layer": False}, {"group_layer": False},
    {"se3_block": False}, {"seed_points": False}, {"sampling": "random"},
    {"radial_kernel_layer": False, "scale_invariant_layer": False},
])
def test_every_ablation_trains_and_infers(ablation):
    torch.manual_seed(0)
    model = SelfSRPE(tiny(**ablation))
    batch = random_batch(dtype=torch.float32, valid=[64, 37])
    _training_loss(model, batch, latent_used=False).backward()
    missing = {n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0}
    unused = _unused_before_refining(model)
    if not (ablation.get("radial_kernel_layer", True) or ablation.get("scale_invariant_layer", True)):
        # Both invariant layers off: the ε-network's blocks (no group branch) read no neighbour,
        # so its prior branch is dead by construction (see AblationConfig); the run must still work.
        assert all(n.startswith(("denoiser.", "latent.", "encoder.")) for n in missing)
    elif ablation.get("radial_kernel_layer", True):
        assert missing == unused, sorted(missing ^ unused)  # no ablation leaves dead layers behind
    else:
        # Without the radial convolution, seed features reach the centres only if the radial-kernel
        # choice (not differentiable) picks a seed, so the previous stage's prior update may or may
        # not get a gradient on a given batch; everything else must.
        prior_update = {n for n in missing if n.startswith(f"encoder.stages.{len(TINY.encoder.radii) - 2}.")}
        assert missing - prior_update == unused, sorted((missing - prior_update) ^ unused)
    model.start_refinement()
    est = model.eval().estimate(batch, generator=torch.Generator().manual_seed(0))
    assert torch.isfinite(est.shape).all() and est.shape.shape == (2, TINY.shape_points, 3)


def test_a_reverse_step_and_both_samplers_keep_the_prior_untouched():
    torch.manual_seed(0)
    model = SelfSRPE(TINY).eval()
    model.start_refinement()
    _, priors, _ = _inputs()
    kept = priors.clone()
    latent = torch.randn(2, TINY.encoder.latent_channels)
    g = torch.Generator().manual_seed(0)
    x_T = initial_points(model.schedule, priors, TINY.shape_points, "prior", g)
    x = ddpm_step(model.schedule, lambda x, t: model.epsilon(x, t, priors, latent), x_T, 100, g)
    assert x.shape == x_T.shape and torch.isfinite(x).all() and not torch.equal(x, x_T)
    for sampler in ("full", "fast"):
        shapes = model.reconstruct(priors, latent, sampler, generator=torch.Generator().manual_seed(1))
        assert shapes.shape == (2, TINY.shape_points, 3) and torch.isfinite(shapes).all()
    assert torch.equal(priors, kept)
    with pytest.raises(ValueError, match="accepted: full, fast"):
        model.reconstruct(priors, latent, "slow", generator=g)


def test_estimate_picks_the_pair_with_the_smallest_chamfer_distance():
    torch.manual_seed(0)
    model = SelfSRPE(dataclasses.replace(TINY, selection_points=0)).eval()
    batch = random_batch(dtype=torch.float32, valid=[64, 30])
    est = model.estimate(batch, generator=torch.Generator().manual_seed(0))
    encoded, c, e = model.encode(batch)
    hyp = model.hypotheses(encoded, c, e)
    g = hyp.rotations.shape[1]
    pi, si = torch.arange(g).repeat_interleave(g), torch.arange(g).repeat(g)
    d = chamfer_squared(pose_shapes(est.shape, hyp.rotations[:, pi], hyp.translations[:, pi], hyp.scales[:, si]),
                        batch.points, batch.mask)
    assert torch.allclose(est.selection.distance, d.min(1).values)
    assert torch.allclose(est.rotation, hyp.rotations[torch.arange(2), est.selection.pose_index])


def test_timestep_embedding_distinguishes_timesteps():
    emb = sinusoidal_embedding(torch.arange(1, 101), 32)
    assert emb.shape == (100, 32)
    assert torch.cdist(emb, emb).add(torch.eye(100) * 10).min() > 0.05


def test_model_config_from_yaml(tmp_path):
    path = tmp_path / "model.yaml"
    path.write_text("observed_points: 128\nencoder:\n  channels: 16\n  radii: [0.4, 0.6, 0.9, 1.2]\n"
                    "ablation:\n  sampling: fps\n  group_layer: false\n")
    cfg = load_model_config(path)
    assert cfg.observed_points == 128 and cfg.encoder.channels == 16 and cfg.ablation.sampling == "fps"
    assert not cfg.ablation.group_layer and cfg.encoder.radii == (0.4, 0.6, 0.9, 1.2)
    path.write_text("encoder:\n  chanels: 16\n")
    with pytest.raises(ConfigError, match=r"encoder: unknown key 'chanels'"):
        load_model_config(path)
    path.write_text("ablation:\n  sampling: grid\n")
    with pytest.raises(ConfigError, match="accepted: shape_guided, fps, random, uniform"):
        load_model_config(path)
    path.write_text("diffusion:\n  num_steps: 50\n  beta_end: 0.08\n")
    assert SelfSRPE(dataclasses.replace(TINY, diffusion=load_model_config(path).diffusion)).schedule.num_steps == 50
    path.write_text("fast_steps: 20\ndiffusion:\n  num_steps: 10\n")
    with pytest.raises(ConfigError, match="exceeds diffusion.num_steps"):
        load_model_config(path)
    path.write_text("diffusion:\n  beta_start: 0.1\n  beta_end: 0.05\n")
    with pytest.raises(ConfigError, match=r"model.yaml.diffusion: need 0 < beta_start <= beta_end"):
        load_model_config(path)
    path.write_text("encoder:\n  channels: 30\n  attention_heads: 4\n")
    with pytest.raises(ConfigError, match="divisible"):
        load_model_config(path)


@pytest.mark.parametrize("refine", [False, True])
def test_checkpoint_round_trip_restores_config_phase_and_outputs(tmp_path, refine):
    from selfsrpe.model.checkpoint import load_checkpoint, save_checkpoint

    torch.manual_seed(0)
    model = SelfSRPE(tiny(sampling="fps")).eval()
    if refine:
        model.start_refinement()
        with torch.no_grad():
            for p in model.refined.residual_out.parameters():
                p.normal_()
    x_t, priors, t = _inputs()
    latent = torch.randn(2, TINY.encoder.latent_channels) if refine else None
    path = save_checkpoint(model, tmp_path / "run" / "model.pt", extra={"step": 7})
    restored, extra = load_checkpoint(path)
    assert extra == {"step": 7} and restored.phase == model.phase and restored.config == model.config
    assert torch.equal(restored.eval().epsilon(x_t, t, priors, latent), model.epsilon(x_t, t, priors, latent))
    assert not (tmp_path / "run" / "model.pt.tmp").exists()


def test_loading_something_else_names_the_file(tmp_path):
    from selfsrpe.model.checkpoint import load_checkpoint

    bad = tmp_path / "weights.pt"
    torch.save({"a": 1}, bad)
    with pytest.raises(ConfigError, match="weights.pt: not a Self-SRPE checkpoint"):
        load_checkpoint(bad)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_checkpoint(tmp_path / "missing.pt")


def test_model_command_describes_the_network_and_draws_the_pyramid(clean_dataset, tmp_path, capsys):
    import yaml

    from selfsrpe.cli import main
    from selfsrpe.model.checkpoint import save_checkpoint

    config = tmp_path / "model.yaml"
    config.write_text(yaml.safe_dump({"observed_points": 64, "prior_points": 32, "shape_points": 32,
                                      "encoder": {"channels": 8, "attention_heads": 2, "neighbours": 8}}))
    out = tmp_path / "figures"
    assert main(["model", "--config", str(config), "--refine", "--data", str(clean_dataset), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "phase: refine" in text and "| refined.copy |" in text and "| **total** |" in text
    pictures = sorted(out.glob("pyramid_scene_*_instance_*.png"))
    assert pictures and all(p.stat().st_size > 5000 for p in pictures)
    torch.manual_seed(0)
    save_checkpoint(SelfSRPE(TINY), tmp_path / "run" / "model.pt")
    assert main(["model", "--checkpoint", str(tmp_path / "run")]) == 0
    assert "phase: pretrain" in capsys.readouterr().out
    assert main(["model", "--checkpoint", str(tmp_path / "run"), "--config", str(config)]) == 2
    assert "not both" in capsys.readouterr().err


@pytest.mark.parametrize("sampling", ["shape_guided", "fps", "random", "uniform"])
def test_instances_with_one_or_three_points_stay_finite(sampling):
    """Far fewer points than a stage keeps: padding is picked, masks carry it, nothing turns NaN."""
    torch.manual_seed(0)
    model = SelfSRPE(tiny(sampling=sampling))
    model.start_refinement()
    batch = random_batch(dtype=torch.float32, valid=[64, 3])
    encoded, centroid, extent = model.encode(batch, torch.Generator().manual_seed(1))
    hyp = model.hypotheses(encoded, centroid, extent)
    (hyp.translations.sum() + hyp.scales.sum() + model.latent_code(encoded).sum()).backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
    assert encoded.stages[-1].mask[1].sum() <= 3
    est = model.eval().estimate(random_batch(dtype=torch.float32, valid=[64, 1]), generator=torch.Generator())
    assert torch.isfinite(est.shape).all() and torch.isfinite(est.rotation).all() and (est.scale > 0).all()


def test_refinement_follows_the_model_dtype_and_clears_stale_gradients(tmp_path):
    from selfsrpe.model.checkpoint import load_checkpoint, save_checkpoint

    torch.manual_seed(0)
    model = SelfSRPE(TINY).double()
    x_t, priors, t = (v.double() if v.is_floating_point() else v for v in _inputs())
    model.epsilon(x_t, t, priors).sum().backward()
    model.start_refinement()
    assert all(p.grad is None for p in model.denoiser.parameters())
    eps = model.epsilon(x_t, t, priors, torch.randn(2, TINY.encoder.latent_channels, dtype=torch.float64))
    assert eps.dtype == torch.float64
    restored, _ = load_checkpoint(save_checkpoint(model, tmp_path / "model.pt"))
    assert next(restored.parameters()).dtype == torch.float64


def test_without_seed_points_the_prior_still_shapes_the_features():
    torch.manual_seed(0)
    model = SelfSRPE(tiny(seed_points=False, sampling="fps")).eval()
    batch = random_batch(dtype=torch.float32)
    other = InstanceBatch(batch.points, batch.normals, batch.mask, torch.rand_like(batch.priors) - 0.5)
    with torch.no_grad():
        a = model.encode(batch)[0].stages[-1]
        b = model.encode(other)[0].stages[-1]
    assert a.seeds is None and not torch.allclose(a.features, b.features, atol=1e-5)


def test_selection_counts_each_observed_point_once():
    torch.manual_seed(0)
    model = SelfSRPE(TINY).eval()  # selection_points 16 > the 3 valid points of instance 1
    batch = random_batch(dtype=torch.float32, valid=[64, 3])
    est = model.estimate(batch, generator=torch.Generator().manual_seed(0))
    shape = est.shape[1:2]
    from selfsrpe.model.point_ops import farthest_point_sample, gather_points
    scored = gather_points(shape, farthest_point_sample(shape, TINY.selection_points))
    posed = pose_shapes(scored, est.rotation[1:2, None], est.translation[1:2, None], est.scale[1:2, None])
    expected = chamfer_squared(posed, batch.points[1:2, :3])[0, 0]
    assert torch.allclose(est.selection.distance[1], expected, rtol=1e-5)


def test_initial_weights_follow_the_seed_and_leave_the_global_generator_alone():
    state = torch.random.get_rng_state()
    a, b, c = (SelfSRPE.initialised(TINY, seed).state_dict() for seed in (3, 3, 4))
    assert torch.equal(torch.random.get_rng_state(), state), "initialisation moved torch's global generator"
    assert all(torch.equal(a[k], b[k]) for k in a), "same seed, different initial weights"
    assert any(not torch.equal(a[k], c[k]) for k in a if a[k].is_floating_point()), "the seed is ignored"


def test_prior_offsets_give_the_denoiser_the_direction_to_the_prior():
    """``denoiser.prior_offsets``: x_t and its offsets to the k nearest prior points enter the point
    embedding and the head (nearest first), and the refined network still starts at the pretrained one."""
    from selfsrpe.model.config import DenoiserConfig

    cfg = dataclasses.replace(TINY, denoiser=dataclasses.replace(TINY.denoiser, prior_offsets=4))
    torch.manual_seed(0)
    model = SelfSRPE(cfg).eval()
    x_t, priors, t = _inputs()
    inputs = model.denoiser.point_inputs(x_t, priors)
    assert inputs.shape == (2, TINY.shape_points, 3 + 12)
    torch.testing.assert_close(inputs[..., :3], x_t)
    nearest = ((priors[:, None] - x_t[:, :, None]) ** 2).sum(-1).argmin(-1)
    expected = torch.gather(priors, 1, nearest[..., None].expand(-1, -1, 3)) - x_t
    torch.testing.assert_close(inputs[..., 3:6], expected)
    before = model.epsilon(x_t, t, priors)
    assert before.shape == x_t.shape and torch.isfinite(before).all()
    model.start_refinement()
    latent = torch.randn(2, TINY.encoder.latent_channels)
    assert torch.equal(model.epsilon(x_t, t, priors, latent), before)
    with pytest.raises(ConfigError, match="prior_offsets"):
        DenoiserConfig(prior_offsets=-1)
    assert DenoiserConfig().prior_offsets == 0  # off by default: the paper's network, old checkpoints load
