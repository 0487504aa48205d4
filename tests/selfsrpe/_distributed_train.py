"""Helper of test_training_distributed.py: one tiny training run, under torchrun or alone.

``python tests/selfsrpe/_distributed_train.py DATA OUT [OBSERVED RENDERED]`` trains ``DISTRIBUTED_TRAINING`` (the tiny
config of test_training.py, 2 pretrain + 2 refine steps, 1 thread per process; OBSERVED RENDERED
override its slots per step) on DATA into OUT.
Under ``torchrun --nproc_per_node N`` each process builds its share of the slots and rank 0
writes OUT; alone it is the 1-process reference.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from selfsrpe.training.config import PhaseConfig  # noqa: E402
from tests.selfsrpe.test_training import TINY_TRAINING  # noqa: E402

DISTRIBUTED_TRAINING = dataclasses.replace(
    TINY_TRAINING, pretrain=PhaseConfig(steps=2, warmup_steps=1),
    refine=PhaseConfig(steps=2, warmup_steps=1, learning_rate=5e-4), threads=1)


def main(argv: list[str]) -> int:
    from selfsrpe.training.trainer import train

    data, out, *split = argv
    config = DISTRIBUTED_TRAINING
    if split:  # observed_per_step rendered_per_step, e.g. "3 1": a process without a self-render slot
        config = dataclasses.replace(config, observed_per_step=int(split[0]), rendered_per_step=int(split[1]))
    train([data], out, config, progress=False)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
