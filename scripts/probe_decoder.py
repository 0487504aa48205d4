"""How well a checkpoint's base ε-network denoises, measured on stretched category priors.

    python scripts/probe_decoder.py --checkpoint out/ref_sw025/pretrained.pt --data data/val2_tabletop

The targets are the self-renders' shapes (``selfsrpe.training.self_render``): each category prior
stretched per axis by a factor drawn from ``--stretch`` and re-normalised (NOCS convention). Only
the priors of ``--data`` are read, no ground truth. For ``--shapes`` targets per category the
script reports, as Chamfer distances x 1e3 (``selfsrpe.evaluation.errors.chamfer_distance``; the
reconstruction's ``shape_points`` points against the whole stretched prior):

- ``one_step``: per timestep t, the network's x0 estimate from x_t = q(x_t | target), that is
  (x_t - sqrt(1 - alpha_bar_t) eps_hat) / sqrt(alpha_bar_t);
- ``noisy``: the same without the network, x_t / sqrt(alpha_bar_t) (what denoising must beat);
- ``ddim``: the few-step sampler's reconstruction, started as at inference (``SelfSRPE.sample_shapes``,
  ``fast``);
- ``prior``: the unstretched prior, subsampled to the same number of points: what a decoder that
  ignored the target entirely would score.

Both run in the checkpoint's shape space (``selfsrpe.diffusion.shape_space``: in the deformation
space, x_t and the x0 estimate are the anchors plus the scaled deformation). The base network
(``model.denoiser``) is probed in both phases: the refined one needs an
observation's latent, which a stretched prior does not have. Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from selfsrpe.evaluation.errors import chamfer_distance  # noqa: E402
from selfsrpe.model.checkpoint import load_checkpoint  # noqa: E402
from selfsrpe.training.config import RenderConfig  # noqa: E402
from selfsrpe.training.self_render import PriorRenderer  # noqa: E402
from simgen.dataset.formats import open_observations  # noqa: E402

TIMESTEPS = (1, 2, 3, 5, 8, 12, 20, 40, 70)


@torch.no_grad()
def probe(checkpoint: Path, data: Path, shapes: int, stretch: tuple[float, float], seed: int) -> dict:
    model, _ = load_checkpoint(checkpoint)
    model.eval()
    priors = open_observations(data, "native").priors()
    renderer = PriorRenderer(priors, RenderConfig(stretch=stretch))  # its stretched priors are the targets
    rng = np.random.default_rng(seed)
    generator = torch.Generator().manual_seed(seed)
    m, r = model.config.shape_points, model.config.prior_points
    schedule, space = model.schedule, model.shape_space
    one_step = {t: [] for t in TIMESTEPS}
    noisy = {t: [] for t in TIMESTEPS}
    ddim, prior_cd = [], []
    for category, prior in sorted(renderer.priors.items()):
        for _ in range(shapes):
            target, _ = renderer.stretched(category, rng)
            x0 = torch.as_tensor(target[rng.choice(len(target), m, replace=len(target) < m)], dtype=torch.float32)[None]
            cond = torch.as_tensor(prior[rng.choice(len(prior), r, replace=len(prior) < r)], dtype=torch.float32)[None]
            anchors = space.target_anchors(x0, cond)
            z0 = space.to_z(x0, anchors)
            for t in TIMESTEPS:
                tt = torch.tensor([t])
                alpha_bar = schedule.alpha_bars[t]
                z_t = schedule.q_sample(z0, tt, torch.randn(x0.shape, generator=generator))
                eps = model.denoiser(space.to_x(z_t, anchors), cond, tt, anchors)
                x0_hat = space.to_x((z_t - (1 - alpha_bar).sqrt() * eps) / alpha_bar.sqrt(), anchors)
                one_step[t].append(chamfer_distance(x0_hat[0].numpy(), target) * 1e3)
                noisy[t].append(chamfer_distance(space.to_x(z_t / alpha_bar.sqrt(), anchors)[0].numpy(), target) * 1e3)
            shape = model.sample_shapes(lambda x, t, a: model.denoiser(x, cond, t, a), cond, "fast", generator=generator)
            ddim.append(chamfer_distance(shape[0].numpy(), target) * 1e3)
            prior_cd.append(chamfer_distance(prior[rng.choice(len(prior), m, replace=len(prior) < m)], target) * 1e3)
    mean = lambda v: round(float(np.mean(v)), 3)  # noqa: E731
    return {
        "checkpoint": str(checkpoint), "data": str(data), "shapes_per_category": shapes, "stretch": list(stretch),
        "shape_points": m, "fast_steps": model.config.fast_steps, "chamfer_units": "x 1e-3",
        "one_step": {str(t): mean(v) for t, v in one_step.items()},
        "noisy": {str(t): mean(v) for t, v in noisy.items()},
        "ddim": mean(ddim), "prior": mean(prior_cd),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", type=Path, required=True, help="a Self-SRPE checkpoint (its base network is probed)")
    p.add_argument("--data", type=Path, required=True, help="a dataset folder: only its category priors are read")
    p.add_argument("--shapes", type=int, default=4, help="stretched targets per category (default 4)")
    p.add_argument("--stretch", type=float, nargs=2, default=(0.8, 1.25), metavar=("LOW", "HIGH"),
                   help="per-axis stretch range of the targets (default 0.8 1.25, the self-renders')")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.shapes < 1:
        p.error(f"--shapes must be >= 1, got {args.shapes}")
    if not 0 < args.stretch[0] <= args.stretch[1]:
        p.error(f"--stretch needs 0 < LOW <= HIGH, got {args.stretch}")
    torch.set_num_threads(1)
    print(json.dumps(probe(args.checkpoint, args.data, args.shapes, tuple(args.stretch), args.seed), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
