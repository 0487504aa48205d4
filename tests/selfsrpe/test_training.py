"""selfsrpe train: resumable and reproducible runs, the self-supervision boundary, the pieces of the objective."""

from __future__ import annotations

import ast
import dataclasses
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from simgen.config import ConfigError, load_dataclass
from selfsrpe.model.checkpoint import load_checkpoint
from selfsrpe.model.hypotheses import pose_shapes
from selfsrpe.model.pose_score import ScoreConfig, up_in_camera, visible_mask, visible_score
from selfsrpe.training.config import LossWeights, PhaseConfig, TrainingConfig, load_training_config
from selfsrpe.training.objectives import anchor_angles, fit_stretch, render_pose_loss
from selfsrpe.training.trainer import train
from tests.selfsrpe.model_fixtures import TINY

REPO = Path(__file__).resolve().parents[2]

TINY_TRAINING = TrainingConfig(
    seed=5, model=dataclasses.replace(TINY, pairing="diagonal", score=ScoreConfig(kind="visible", upright_weight=0.5)),
    pretrain=PhaseConfig(steps=3, warmup_steps=1), refine=PhaseConfig(steps=3, warmup_steps=1, learning_rate=5e-4),
    observed_per_step=2, rendered_per_step=2, checkpoint_every=2, log_every=1, score_points=24)


def _weights(run: Path) -> dict[str, torch.Tensor]:
    model, _ = load_checkpoint(run / "model.pt")
    return model.state_dict()


def _same_weights(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def full_run(clean_dataset, tmp_path_factory) -> Path:
    return train([clean_dataset], tmp_path_factory.mktemp("runs") / "full", TINY_TRAINING, progress=False)


def test_run_writes_model_log_curves_and_config(full_run):
    for name in ("model.pt", "checkpoint.pt", "log.jsonl", "loss_curves.png", "config.yaml"):
        assert (full_run / name).is_file(), name
    records = [json.loads(line) for line in (full_run / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records] == list(range(1, 7))
    assert [r["phase"] for r in records] == ["pretrain"] * 3 + ["refine"] * 3
    for r in records:
        assert {"diffusion", "render_pose", "observed_score", "loss", "lr"} <= set(r)
        assert np.isfinite(r["loss"])
    model, extra = load_checkpoint(full_run / "model.pt")
    assert model.phase == "refine" and extra["step"] == 6 and extra["supervised"] is False
    assert model.config.score.kind == "visible"


def test_same_seed_same_run_and_resume_reaches_the_same_weights(clean_dataset, full_run, tmp_path):
    again = train([clean_dataset], tmp_path / "again", TINY_TRAINING, progress=False)
    assert _same_weights(_weights(full_run), _weights(again))
    # a run killed after step 4 (checkpoint at step 4, refine phase) and one killed after step 3
    # (in the pretrain phase, last checkpoint at step 3, the phase change): both resume to the same weights
    for stop in (3, 5):
        run = tmp_path / f"killed_{stop}"
        train([clean_dataset], run, TINY_TRAINING, progress=False, stop_after=stop)
        assert not (run / "model.pt").exists()
        train([clean_dataset], run, TINY_TRAINING, resume=True, progress=False)
        assert _same_weights(_weights(full_run), _weights(run)), f"resumed after step {stop}"
        steps = [json.loads(line)["step"] for line in (run / "log.jsonl").read_text().splitlines()]
        assert steps == list(range(1, 7)), "the log is cut back to the checkpoint and continued without repeats"
    other = train([clean_dataset], tmp_path / "other_seed", TINY_TRAINING, seed=6, progress=False)
    assert not _same_weights(_weights(full_run), _weights(other))


def test_resume_refuses_another_configuration_and_a_used_folder(clean_dataset, full_run, tmp_path):
    with pytest.raises(FileExistsError, match="not empty"):
        train([clean_dataset], full_run, TINY_TRAINING, progress=False)
    with pytest.raises(ConfigError, match="another configuration"):
        train([clean_dataset], full_run, dataclasses.replace(TINY_TRAINING, seed=9), resume=True, progress=False)
    with pytest.raises(FileNotFoundError, match="nothing to resume"):
        train([clean_dataset], tmp_path / "none", TINY_TRAINING, resume=True, progress=False)


def test_trains_with_ground_truth_deleted(clean_dataset, full_run, tmp_path):
    data = tmp_path / "unlabeled"
    shutil.copytree(clean_dataset, data)
    shutil.rmtree(data / "ground_truth")
    run = train([data], tmp_path / "run", TINY_TRAINING, progress=False)
    assert _same_weights(_weights(full_run), _weights(run)), "ground truth must not influence training"


def _imports(path: Path) -> set[str]:
    """Modules a source file imports (absolute names; relative imports resolved in selfsrpe.training)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return out


def _module_file(name: str) -> Path | None:
    for candidate in (REPO / (name.replace(".", "/") + ".py"), REPO / name.replace(".", "/") / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _is_ground_truth(name: str) -> bool:
    """The native ground-truth reader, or a ground-truth module of an importer
    (``simgen.dataset.*_truth``: formats_truth, import_nocs_truth, import_bop_truth, ...)."""
    forbidden = "simgen.dataset.ground_truth_reader"
    if name == forbidden or name.startswith(forbidden + "."):
        return True
    parts = name.split(".")
    return parts[:2] == ["simgen", "dataset"] and len(parts) > 2 and parts[2].endswith("_truth")


def test_no_training_module_but_the_supervised_reference_reaches_the_ground_truth_reader():
    training = sorted((REPO / "selfsrpe" / "training").glob("*.py"))
    assert len(training) >= 8
    truth_modules = sorted(p.stem for p in (REPO / "simgen" / "dataset").glob("*_truth.py"))
    assert {"formats_truth", "import_nocs_truth", "import_bop_truth"} <= set(truth_modules)

    def reaches(start: Path) -> list[str]:
        seen, stack, chain = set(), [(start, [start.stem])], []
        while stack:
            path, trail = stack.pop()
            for name in _imports(path):
                if _is_ground_truth(name):
                    chain.append(" -> ".join(trail + [name]))
                    continue
                if not (name.startswith("selfsrpe") or name.startswith("simgen")):
                    continue
                target = _module_file(name)
                if target is not None and target not in seen:
                    seen.add(target)
                    stack.append((target, trail + [name]))
        return chain

    offenders = {p.name: reaches(p) for p in training if p.name != "supervised.py"}
    assert not any(offenders.values()), offenders
    assert reaches(REPO / "selfsrpe" / "training" / "supervised.py"), "the reference does read ground truth"


def test_configuration_rejects_unknown_keys_and_bad_values(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("pretrain: {stepz: 3}\n")
    with pytest.raises(ConfigError, match="stepz"):
        load_training_config(bad)
    with pytest.raises(ConfigError, match="render_pose"):
        load_dataclass(TrainingConfig, {"refine": {"losses": {"render_pose": -1}}}, "cfg")
    good = tmp_path / "good.yaml"
    good.write_text("pretrain: {steps: 7, losses: {observed_score: 0}}\n")
    cfg = load_training_config(good)
    assert cfg.pretrain.steps == 7 and cfg.pretrain.losses == LossWeights(observed_score=0.0)
    with pytest.raises(ConfigError, match="shape_fit_bounds"):
        load_dataclass(TrainingConfig, {"shape_fit_bounds": [1.1, 1.3]}, "cfg")


def test_a_deformation_space_run_trains_and_reports_shapes_as_dense_as_the_prior(clean_dataset, tmp_path):
    """``denoiser.shape_space: deformation`` end to end: both phases train (with the observed shape
    targets fitted within ``shape_fit_bounds``), and the estimator reports each instance's whole
    prior moved by the sampled deformation."""
    from selfsrpe.estimators.network import NetworkEstimator
    from simgen.dataset.observation_reader import ObservationReader

    model = dataclasses.replace(TINY_TRAINING.model, denoiser=dataclasses.replace(
        TINY_TRAINING.model.denoiser, shape_space="deformation"))
    config = dataclasses.replace(TINY_TRAINING, model=model, shape_fit_bounds=(0.9, 1.1))
    run = train([clean_dataset], tmp_path / "run", config, progress=False)
    losses = [json.loads(line)["diffusion"] for line in (run / "log.jsonl").read_text().splitlines()]
    assert len(losses) == config.total_steps and all(np.isfinite(losses))
    reader = ObservationReader(clean_dataset)
    priors = reader.priors()
    scene = reader.scene(reader.indices[0])
    (view,) = NetworkEstimator.from_checkpoint(run / "model.pt").estimate(scene, priors)
    assert view
    for e in view:
        prior = priors[e.category]
        assert e.shape.shape == prior.shape and np.isfinite(e.shape).all()
        # the prior moved by the sampled deformation, not the prior itself
        assert not np.allclose(e.shape, prior)


def test_visible_mask_keeps_the_front_of_a_sphere_and_drops_its_back():
    g = torch.Generator().manual_seed(0)
    d = torch.nn.functional.normalize(torch.randn(2000, 3, generator=g, dtype=torch.float64), dim=-1)
    posed = (0.05 * d + torch.tensor([0.0, 0.0, 0.8], dtype=torch.float64))[None, None]
    vis = visible_mask(posed, torch.tensor([[0.1]], dtype=torch.float64), grid_cells=14, depth_tolerance=0.06)[0, 0]
    front, back = d[:, 2] < -0.6, d[:, 2] > 0.3
    assert vis[front].float().mean() > 0.95 and vis[back].float().mean() < 0.05  # a lone back point in a limb cell survives


def test_visible_score_prefers_the_true_pose_and_the_upright_term_breaks_the_flip():
    # A box-like prior (three slabs of different size) seen partly: the truth scores best.
    g = torch.Generator().manual_seed(1)
    shape = (torch.rand(300, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([0.3, 0.8, 0.5], dtype=torch.float64)
    R_true = torch.eye(3, dtype=torch.float64)
    flip = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))
    t = torch.tensor([0.0, 0.0, 0.9], dtype=torch.float64)
    rots = torch.stack([R_true, flip])[None]
    posed = pose_shapes(shape[None], rots, t.expand(1, 2, 3), torch.full((1, 2), 0.2, dtype=torch.float64))
    vis = visible_mask(posed[:, :1], torch.full((1, 1), 0.2, dtype=torch.float64))[0, 0]
    observed = posed[0, 0][vis][None]
    mask = torch.ones(observed.shape[:2], dtype=torch.bool)
    up = torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64)  # NOCS y of the truth is "up" here
    plain = visible_score(posed, torch.full((1, 2), 0.2, dtype=torch.float64), observed, mask, ScoreConfig(kind="visible"))
    upright = visible_score(posed, torch.full((1, 2), 0.2, dtype=torch.float64), observed, mask,
                            ScoreConfig(kind="visible", upright_weight=0.5), rots, up)
    assert plain[0, 0] < 1e-12 <= plain[0, 1] + 1e-12
    assert torch.allclose(upright[0, 1] - plain[0, 1], torch.tensor(1.0, dtype=torch.float64))  # 0.5 * (1 - (-1))
    assert torch.allclose(upright[0, 0], plain[0, 0])



def test_shape_weight_scales_only_the_shape_to_observation_term():
    # Observed: the front half of a box. Hypothesis 0 is the truth, 1 is 30 % larger (sticks out where
    # nothing was observed). The score is A + w * B per hypothesis, B > 0 for the larger one, so a
    # smaller shape_weight charges the larger hypothesis less and never changes the truth's score (0).
    g = torch.Generator().manual_seed(2)
    shape = (torch.rand(300, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([0.5, 0.8, 0.4], dtype=torch.float64)
    rots = torch.eye(3, dtype=torch.float64).expand(1, 2, 3, 3)
    t = torch.tensor([0.0, 0.0, 0.9], dtype=torch.float64).expand(1, 2, 3)
    scales = torch.tensor([[0.2, 0.26]], dtype=torch.float64)
    posed = pose_shapes(shape[None], rots, t, scales)
    observed = posed[0, 0][visible_mask(posed[:, :1], scales[:, :1])[0, 0]][None]
    mask = torch.ones(observed.shape[:2], dtype=torch.bool)
    score = {w: visible_score(posed, scales, observed, mask, ScoreConfig(kind="visible", shape_weight=w))[0]
             for w in (1.0, 0.5, 0.25)}
    assert torch.allclose(score[1.0][0], torch.zeros((), dtype=torch.float64), atol=1e-12)
    shape_term = 2 * (score[1.0] - score[0.5])
    assert shape_term[1] > 1e-3
    assert torch.allclose(score[0.5] - score[0.25], 0.25 * shape_term)  # linear in the weight
    with pytest.raises(ConfigError, match="shape_weight"):
        ScoreConfig(kind="visible", shape_weight=0.0)

def test_up_in_camera_reads_the_world_z_axis():
    c2w = torch.eye(4)
    c2w[:3, :3] = torch.tensor([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # world z is the camera's -y (OpenCV y points down)
    assert torch.allclose(up_in_camera(c2w), torch.tensor([0.0, -1.0, 0.0]))


def test_anchor_angles_and_render_pose_loss_vanish_at_the_truth():
    from selfsrpe.geometry.rotation_group import icosahedral_rotations
    from selfsrpe.model.network import Hypotheses

    group = torch.as_tensor(np.array(icosahedral_rotations()))
    R = group[7][None]
    angles = anchor_angles(group, R, torch.tensor([False]))
    assert int(angles.argmin()) == 7 and float(angles[0, 7]) < 1e-6
    sym = anchor_angles(group, R, torch.tensor([True]))
    same_y = int(((group[:, :, 1] - R[0, :, 1]).norm(dim=-1) < 1e-9).sum())
    assert same_y >= 2 and int((sym[0] < 1e-6).sum()) == same_y  # every element that maps e_y where R does
    hyp = Hypotheses(rotations=R[:, None].expand(1, 60, 3, 3), translations=torch.zeros(1, 60, 3, dtype=R.dtype),
                     scales=torch.full((1, 60), 0.3, dtype=R.dtype))
    parts = render_pose_loss(hyp, group, R, torch.zeros(1, 3, dtype=R.dtype), torch.tensor([0.3], dtype=R.dtype),
                             torch.tensor([False]), torch.tensor([0.1], dtype=R.dtype), np.radians(40))
    assert all(float(v) < 1e-5 for v in parts.values())
    wrong = render_pose_loss(hyp, group, group[20][None], torch.zeros(1, 3, dtype=R.dtype),
                             torch.tensor([0.3], dtype=R.dtype), torch.tensor([False]),
                             torch.tensor([0.1], dtype=R.dtype), np.radians(40))
    assert float(wrong["rotation"]) > 0.5


def test_fit_stretch_recovers_a_per_axis_stretch():
    g = torch.Generator().manual_seed(2)
    prior = (torch.rand(1, 400, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([0.5, 0.6, 0.62], dtype=torch.float64)
    stretch = torch.tensor([1.2, 0.9, 1.0], dtype=torch.float64)
    target = prior * stretch
    lo, hi = target.min(1).values, target.max(1).values
    target = (target - (lo + hi) / 2) / (hi - lo).norm()
    fitted = fit_stretch(target[:, :200] * 0.98 + 0.0, torch.ones(1, 200, dtype=torch.bool), prior)
    ext = fitted.max(1).values - fitted.min(1).values
    want = hi - lo
    assert torch.allclose(ext / ext.norm(), want / want.norm(), atol=0.03)


def test_cli_trains_and_reports_bad_input(clean_dataset, tmp_path, capsys):
    from selfsrpe.cli import main

    cfg = tmp_path / "tiny.yaml"
    import yaml

    from simgen.config import as_plain_dict

    cfg.write_text(yaml.safe_dump(as_plain_dict(dataclasses.replace(
        TINY_TRAINING, pretrain=PhaseConfig(steps=1, warmup_steps=0), refine=PhaseConfig(steps=1, warmup_steps=0)))))
    assert main(["train", "--data", str(clean_dataset), "--out", str(tmp_path / "run"), "--config", str(cfg)]) == 0
    assert (tmp_path / "run" / "model.pt").is_file()
    assert main(["train", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r2"), "--config", str(cfg)]) == 2
    assert "nowhere" in capsys.readouterr().err


def test_refinement_descends_the_selection_score_from_a_perturbed_pose():
    from selfsrpe.model.pose_refinement import RefinementConfig, _exp_so3, refine_poses

    g = torch.Generator().manual_seed(3)
    shape = (torch.rand(1, 300, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([0.3, 0.8, 0.5], dtype=torch.float64)
    R = torch.eye(3, dtype=torch.float64)[None, None]
    t = torch.tensor([[[0.0, 0.0, 0.9]]], dtype=torch.float64)
    s = torch.full((1, 1), 0.2, dtype=torch.float64)
    posed = pose_shapes(shape, R, t, s)
    observed = posed[0, 0][visible_mask(posed, s)[0, 0]][None]
    mask = torch.ones(observed.shape[:2], dtype=torch.bool)
    score = ScoreConfig(kind="visible")
    R0 = _exp_so3(torch.tensor([[[0.05, -0.08, 0.04]]], dtype=torch.float64)) @ R
    t0, s0 = t + torch.tensor([0.01, -0.008, 0.012], dtype=torch.float64), s * 1.1
    start = visible_score(pose_shapes(shape, R0, t0, s0), s0, observed, mask, score)[0, 0]
    Rr, tr, sr, d = refine_poses(shape, R0, t0, s0, observed, mask, score, None, RefinementConfig(steps=60, learning_rate=0.01))
    assert float(d[0]) < 0.3 * float(start)
    assert float((tr[0] - t[0, 0]).norm()) < float((t0[0, 0] - t[0, 0]).norm())
    angle = torch.arccos(((Rr[0] * R[0, 0]).sum() - 1).clamp(-2, 2) / 2)
    angle0 = torch.arccos(((R0[0, 0] * R[0, 0]).sum() - 1).clamp(-2, 2) / 2)
    assert float(angle) < float(angle0)
    _, _, _, unchanged = refine_poses(shape, R0, t0, s0, observed, mask, score, None, RefinementConfig(steps=0))
    assert torch.allclose(unchanged[0], start)


def test_latent_condition_off_gives_zero_latents():
    from selfsrpe.model.config import AblationConfig
    from selfsrpe.model.network import SelfSRPE
    from tests.selfsrpe.model_fixtures import random_batch

    cfg = dataclasses.replace(TINY, ablation=AblationConfig(latent_condition=False))
    model = SelfSRPE.initialised(cfg, 0)
    encoded, _, _ = model.encode(random_batch(torch.float32))
    assert torch.count_nonzero(model.latent_code(encoded)) == 0
