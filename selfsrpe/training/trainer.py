"""``selfsrpe train``: both phases of Alg. 1 with our pose/size objective, resumable, reproducible.

A run folder holds
- ``config.yaml``: the TrainingConfig (with ``--resume`` the run continues under it; a different
  ``--config`` is refused);
- ``checkpoint.pt``: the latest state (weights, optimiser, phase, step), written atomically every
  ``checkpoint_every`` steps, at the phase change and at the end;
- ``model.pt``: the final network (what ``selfsrpe evaluate --estimator RUN`` loads);
- ``pretrained.pt``: the network at the end of the pretrain phase (the paper's base-model ablation);
- ``log.jsonl``: one record per ``log_every`` steps (step, phase, learning rate, every loss term,
  seconds), cut back to the checkpoint's step when a killed run resumes;
- ``loss_curves.png``: the terms against steps, redrawn at every checkpoint.

Reproducibility: initial weights from ``seed``; step k's batch from ``item_generators(seed, phase,
k, slot)`` per slot (``selfsrpe.training.batches``); the optimiser state is checkpointed. So a
resumed run reaches the weights of an uninterrupted one, and the same seed gives the same run.

Distributed: under ``torchrun --nproc_per_node N`` the loss module is wrapped in
``DistributedDataParallel`` (gloo on CPU, nccl with CUDA); each process builds its share of the
slots and rank 0 writes the run folder.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Sequence

import torch
import yaml
from tqdm import tqdm

from simgen.config import ConfigError, as_plain_dict, load_dataclass
from selfsrpe.model.checkpoint import load_checkpoint, save_checkpoint
from selfsrpe.model.network import SelfSRPE
from selfsrpe.training.batches import PoseLabels, build_step_batch, local_slots
from selfsrpe.training.config import PhaseConfig, TrainingConfig
from selfsrpe.training.curves import draw_loss_curves
from selfsrpe.training.losses import TrainingLoss
from selfsrpe.training.observed import ObservedPool
from selfsrpe.training.self_render import PriorRenderer

CONFIG_NAME, CHECKPOINT_NAME, MODEL_NAME, LOG_NAME = "config.yaml", "checkpoint.pt", "model.pt", "log.jsonl"
PRETRAINED_NAME = "pretrained.pt"


def learning_rate(phase: PhaseConfig, step_in_phase: int) -> float:
    """Linear warm-up to ``learning_rate``, then cosine decay to 10 % of it at the phase's end."""
    if phase.warmup_steps and step_in_phase < phase.warmup_steps:
        return phase.learning_rate * (step_in_phase + 1) / phase.warmup_steps
    span = max(phase.steps - phase.warmup_steps, 1)
    progress = min((step_in_phase - phase.warmup_steps) / span, 1.0)
    return phase.learning_rate * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * progress)))


def phase_at(config: TrainingConfig, step: int) -> tuple[str, int]:
    """The phase of global step ``step`` and the step within it."""
    if step < config.pretrain.steps:
        return "pretrain", step
    return "refine", step - config.pretrain.steps


def _distributed() -> tuple[int, int, bool]:
    """(rank, world size, whether this call started the process group and so must end it)."""
    if "WORLD_SIZE" in os.environ and int(os.environ["WORLD_SIZE"]) > 1:
        import torch.distributed as dist

        started = not dist.is_initialized()
        if started:
            dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        return dist.get_rank(), dist.get_world_size(), started
    return 0, 1, False


def _end_distributed(finished: bool) -> None:
    """End the process group this run started. After a finished run every process first waits for
    the others (rank 0 is still writing the checkpoint when the others are done): a process that
    exits while gloo's threads still talk to its peers aborts ("terminate called without an active
    exception", SIGABRT), which failed a CI run."""
    import torch.distributed as dist

    if not dist.is_initialized():
        return
    if finished:
        dist.barrier()
    dist.destroy_process_group()


def _optimiser(model: SelfSRPE) -> torch.optim.Optimizer:
    return torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-3)


def _truncate_log(path: Path, last_step: int) -> None:
    if not path.exists():
        return
    keep = [line for line in path.read_text().splitlines() if line.strip() and json.loads(line)["step"] <= last_step]
    path.write_text("".join(line + "\n" for line in keep))


class Trainer:
    """Runs (or resumes) one training run; see the module docstring."""

    def __init__(self, data: Sequence[str | Path], out: str | Path, config: TrainingConfig, resume: bool = False,
                 labels: PoseLabels | None = None, progress: bool = True, stop_after: int | None = None,
                 data_format: str | None = None, import_seed: int | None = None):
        self.out, self.config, self.labels = Path(out), config, labels
        self.progress, self.stop_after = progress, stop_after
        self.rank, self.world, self.owns_process_group = _distributed()
        if config.threads:
            torch.set_num_threads(config.threads)
        saved = self.out / CONFIG_NAME
        if resume:
            if not saved.exists():
                raise FileNotFoundError(f"{self.out}: nothing to resume (no {CONFIG_NAME})")
            stored = load_dataclass(TrainingConfig, yaml.safe_load(saved.read_text()), str(saved))
            if stored != config:
                raise ConfigError(f"{saved}: the run was started with another configuration; resume without "
                                  "--config (or with the same one)")
        elif self.out.exists() and any(self.out.iterdir()):
            raise FileExistsError(f"{self.out}: not empty; pick a new --out or pass --resume to continue that run")
        if self.world > 1:  # every process has looked at the folder before rank 0 writes to it
            import torch.distributed as dist

            dist.barrier()
        self.pool = ObservedPool(data, progress=progress and self.rank == 0, data_format=data_format,
                                 import_seed=import_seed)
        self.renderer = PriorRenderer(self.pool.priors, config.render)
        self.meta = {"data": [str(Path(d)) for d in data], "supervised": labels is not None,
                     "observed_instances": len(self.pool), "world_size": self.world}
        if resume and (self.out / CHECKPOINT_NAME).exists():
            self.model, extra = load_checkpoint(self.out / CHECKPOINT_NAME)
            self.step = int(extra["step"])
            self.optimiser = _optimiser(self.model)
            self.optimiser.load_state_dict(extra["optimizer"])
            if extra.get("supervised", False) != (labels is not None):
                raise ConfigError(f"{self.out}: resuming a {'supervised' if extra.get('supervised') else 'self-supervised'} "
                                  "run needs the same --supervised flag")
        else:
            self.model = SelfSRPE.initialised(config.model, config.seed)
            self.step = 0
            self.optimiser = _optimiser(self.model)
            if self.rank == 0:
                self.out.mkdir(parents=True, exist_ok=True)
                saved.write_text(yaml.safe_dump(as_plain_dict(config), sort_keys=False))
        if self.rank == 0:
            _truncate_log(self.out / LOG_NAME, self.step)

    def _save(self) -> None:
        if self.rank != 0:
            return
        save_checkpoint(self.model, self.out / CHECKPOINT_NAME,
                        {"step": self.step, "optimizer": self.optimiser.state_dict(), **self.meta})
        draw_loss_curves(self.out / LOG_NAME, self.out / "loss_curves.png", self.config.pretrain.steps)

    def run(self) -> Path:
        """Train to the end (or to ``stop_after`` steps, for tests of resuming); returns the run folder."""
        cfg = self.config
        loss_module: torch.nn.Module = TrainingLoss(self.model, cfg.assign_angle_deg, self.world, cfg.score_points,
                                                    cfg.shape_fit_bounds)
        ddp = None
        total = cfg.total_steps if self.stop_after is None else min(cfg.total_steps, self.stop_after)
        bar = tqdm(total=cfg.total_steps, initial=self.step, desc="training", unit="step",
                   disable=not self.progress or self.rank != 0)
        log = open(self.out / LOG_NAME, "a") if self.rank == 0 else None
        started = time.perf_counter()
        finished = False
        try:
            while self.step < total:
                phase, k = phase_at(cfg, self.step)
                if phase == "refine" and self.model.refined is None:
                    self.model.start_refinement()
                    self.optimiser = _optimiser(self.model)
                    ddp = None
                if ddp is None and self.world > 1:
                    from torch.nn.parallel import DistributedDataParallel

                    ddp = DistributedDataParallel(loss_module, find_unused_parameters=True)
                phase_cfg = cfg.pretrain if phase == "pretrain" else cfg.refine
                lr = learning_rate(phase_cfg, k)
                for group in self.optimiser.param_groups:
                    group["lr"] = lr
                slots = local_slots(cfg.observed_per_step, cfg.rendered_per_step, self.rank, self.world)
                sb = build_step_batch(self.pool, self.renderer, cfg.model, cfg.seed, phase, k,
                                      cfg.observed_per_step, slots, self.labels)
                counts = {"observed": cfg.observed_per_step, "all": cfg.observed_per_step + cfg.rendered_per_step,
                          "labelled": cfg.rendered_per_step + (cfg.observed_per_step if self.labels is not None else 0)}
                self.model.train()
                self.optimiser.zero_grad(set_to_none=True)
                loss, terms = (ddp or loss_module)(sb, phase_cfg.losses, counts)
                loss.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(
                    [p for p in self.model.parameters() if p.requires_grad], cfg.gradient_clip)
                self.optimiser.step()
                self.step += 1
                # each process's loss is world x its share: the batch's loss is the sum over processes / world
                shown = loss.detach() / self.world
                if self.world > 1:  # one all-reduce, made by every process (the terms have the same names on each)
                    import torch.distributed as dist

                    names = list(terms)
                    summed = torch.stack([shown, *(terms[n] for n in names)])
                    dist.all_reduce(summed)
                    shown, terms = summed[0], dict(zip(names, summed[1:]))
                if log is not None and (self.step % cfg.log_every == 0 or self.step == cfg.total_steps):
                    record = {"step": self.step, "phase": phase, "lr": lr, "loss": float(shown),
                              **{n: float(v) for n, v in terms.items()}, "grad_norm": float(grad_norm),
                              "seconds": round(time.perf_counter() - started, 2)}
                    log.write(json.dumps(record) + "\n")
                    log.flush()
                bar.update(1)
                bar.set_postfix(phase=phase, loss=f"{float(shown):.4f}")
                if self.step % cfg.checkpoint_every == 0 or self.step == cfg.pretrain.steps:
                    self._save()
                if self.step == cfg.pretrain.steps and self.rank == 0:  # the base model alone (ablation V3)
                    save_checkpoint(self.model, self.out / PRETRAINED_NAME, {"step": self.step, **self.meta})
            self._save()
            if self.step >= cfg.total_steps and self.rank == 0:
                save_checkpoint(self.model, self.out / MODEL_NAME, {"step": self.step, **self.meta})
            finished = True
        finally:
            bar.close()
            if log is not None:
                log.close()
            if self.owns_process_group:
                _end_distributed(finished)
        return self.out


def train(data: Sequence[str | Path], out: str | Path, config: TrainingConfig | None = None, resume: bool = False,
          seed: int | None = None, labels: PoseLabels | None = None, progress: bool = True,
          stop_after: int | None = None, data_format: str | None = None, import_seed: int | None = None) -> Path:
    """Train (or resume) a run; ``seed`` overrides the configuration's. Returns the run folder.

    ``data_format``: the datasets' layout, native, nocs or bop (``simgen.dataset.formats``; each
    detected when None); ``import_seed``: the point draw's seed of imports without sidecar."""
    import dataclasses

    config = config or TrainingConfig()
    if seed is not None:
        config = dataclasses.replace(config, seed=seed)
    return Trainer(data, out, config, resume, labels, progress, stop_after, data_format, import_seed).run()
