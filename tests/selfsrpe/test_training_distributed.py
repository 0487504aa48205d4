"""selfsrpe train under torchrun: 2 processes (DDP, gloo) reach the weights of 1 process.

Each process builds its slots of the same global batch and every term is divided by the global
slot count (selfsrpe.training.losses), so DDP's averaged gradient is the 1-process gradient; only
the order of the all-reduce's sums differs, so the weights agree to float32 rounding, not bitwise.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.distributed as dist

from selfsrpe.model.checkpoint import load_checkpoint

REPO = Path(__file__).resolve().parents[2]
HELPER = Path(__file__).with_name("_distributed_train.py")

# float32 weights after 4 Adam steps (lr 1e-3, 5e-4). The all-reduce adds the two halves of each
# gradient in another order than one process's backward: the step-1 gradients differ by <= 7.5e-8
# (relative 1.7e-6), and Adam's division by sqrt(v) enlarges that where a gradient is small; observed
# max |weight difference| 8.9e-7 with the even split (denoiser.down.3.prior_ff.mlp.2.bias; 605 of 987
# tensors not bit-equal) and 2.5e-6 with 3 + 1 (encoder.prior_embedding.fuse.0.weight; 655 of 987).
# A wrong split or normalisation moves weights by about one step (~lr = 5e-4..1e-3), far above this.
ATOL = 1e-5

pytestmark = pytest.mark.skipif(not (dist.is_available() and dist.is_gloo_available()),
                                reason="torch.distributed with the gloo backend is not available in this torch build")


def _run_together(*commands: list[str], timeout: float = 1200) -> None:
    """Run the commands at the same time (each run reads only its own output folder) and check each."""
    env = {k: v for k, v in os.environ.items() if k not in ("WORLD_SIZE", "RANK", "LOCAL_RANK", "MASTER_ADDR",
                                                            "MASTER_PORT")}
    env.setdefault("PYOPENGL_PLATFORM", "egl")
    env["OMP_NUM_THREADS"] = "1"
    running = [subprocess.Popen(args, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
               for args in commands]
    try:
        outputs = [p.communicate(timeout=timeout) for p in running]
    finally:
        for p in running:
            if p.poll() is None:
                p.kill()
    for args, p, (stdout, stderr) in zip(commands, running, outputs):
        assert p.returncode == 0, f"{args} failed ({p.returncode}):\n{stdout[-4000:]}\n{stderr[-4000:]}"


# (observed, rendered) slots per step: 2 + 2 splits evenly; with 3 + 1 rank 1 has no self-render
# (no render_* terms of its own, yet it must join the same all-reduces as rank 0)
@pytest.mark.parametrize("split", [(2, 2), (3, 1)], ids=["even", "rank1_without_render"])
def test_two_processes_reach_the_weights_of_one(clean_dataset, tmp_path, split):
    single, double = tmp_path / "one", tmp_path / "two"
    slots = [str(n) for n in split]
    _run_together([sys.executable, str(HELPER), str(clean_dataset), str(single), *slots],
                  [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--standalone",
                   str(HELPER), str(clean_dataset), str(double), *slots])
    a, extra_a = load_checkpoint(single / "model.pt")
    b, extra_b = load_checkpoint(double / "model.pt")
    assert extra_a["world_size"] == 1 and extra_b["world_size"] == 2
    assert extra_a["step"] == extra_b["step"] == 4 and a.phase == b.phase == "refine"
    wa, wb = a.state_dict(), b.state_dict()
    assert wa.keys() == wb.keys()
    worst = {k: float((wa[k].double() - wb[k].double()).abs().max()) for k in wa if wa[k].is_floating_point()}
    for k in wa:
        if not wa[k].is_floating_point():
            assert torch.equal(wa[k], wb[k]), k
    name = max(worst, key=worst.get)
    differing = sum(not torch.equal(wa[k], wb[k]) for k in wa)
    print(f"DDP vs 1 process: max |difference| {worst[name]:.3g} ({name}); {differing} of {len(wa)} tensors differ")
    assert worst[name] <= ATOL, f"largest difference {worst[name]:.3g} in {name}"
    # rank 0 alone wrote the run folder, and the logged terms are those of the whole batch
    assert sorted(p.name for p in double.iterdir()) == sorted(p.name for p in single.iterdir())
    la = [json.loads(line) for line in (single / "log.jsonl").read_text().splitlines()]
    lb = [json.loads(line) for line in (double / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in la] == [r["step"] for r in lb] == [1, 2, 3, 4]
    for ra, rb in zip(la, lb):
        assert ra.keys() == rb.keys() and ra["phase"] == rb["phase"]
        for key in sorted(set(ra) - {"seconds", "phase"}):
            assert rb[key] == pytest.approx(ra[key], rel=1e-5, abs=1e-6), (ra["step"], key, ra[key], rb[key])
