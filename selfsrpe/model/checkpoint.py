"""Save and restore a Self-SRPE network with its configuration and training phase.

A checkpoint is one ``torch.save`` file holding ``format``, the ModelConfig as plain data, the
phase ("pretrain" | "refine"), the state dict and whatever ``extra`` the caller adds (step,
optimiser state, metrics: plain data — tensors, numbers, strings, lists, dicts — since loading
uses ``torch.load(weights_only=True)``, which runs no pickled code). It is written to a temporary
file and renamed into place, so a crash mid-write never leaves a truncated checkpoint where a
good one was.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from simgen.config import ConfigError, as_plain_dict, load_dataclass
from selfsrpe.model.config import ModelConfig
from selfsrpe.model.network import SelfSRPE

FORMAT = "selfsrpe-checkpoint-1"


def save_checkpoint(model: SelfSRPE, path: str | Path, extra: dict[str, Any] | None = None) -> Path:
    """Write ``model`` (config, phase, weights) and ``extra`` to ``path`` atomically; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": FORMAT, "config": as_plain_dict(model.config), "phase": model.phase,
               "state_dict": model.state_dict(), "extra": extra or {}}
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> tuple[SelfSRPE, dict[str, Any]]:
    """Rebuild the network saved at ``path``; returns it and the saved ``extra``."""
    path = Path(path)
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such checkpoint") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise ConfigError(f"{path}: not a Self-SRPE checkpoint (format {found!r}, expected {FORMAT!r})")
    if payload["phase"] not in ("pretrain", "refine"):
        raise ConfigError(f"{path}: unknown phase {payload['phase']!r}; accepted: pretrain, refine")
    # The modules' initial weights are overwritten below: draw them on a forked CPU generator, so
    # that loading a checkpoint leaves torch's global random state as it was.
    with torch.random.fork_rng(devices=[]):
        model = SelfSRPE(load_dataclass(ModelConfig, payload["config"], f"{path}: config"))
        if payload["phase"] == "refine":
            model.start_refinement()
    state = payload["state_dict"]
    reference = next((v for v in state.values() if v.is_floating_point()), None)
    if reference is not None:  # rebuild on the saved weights' dtype and the requested device
        model.to(device=reference.device, dtype=reference.dtype)
    model.load_state_dict(state)
    return model, payload["extra"]
