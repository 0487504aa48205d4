"""Loss-curve pictures from a run's ``log.jsonl``."""

from __future__ import annotations

import json
from pathlib import Path

TERMS = ("loss", "diffusion", "render_pose", "observed_score", "render_rotation", "render_translation", "render_scale")


def draw_loss_curves(log: Path, out: Path, phase_change: int | None = None) -> Path | None:
    """One panel per logged term against the step (log scale), the phase change marked; None if no log yet."""
    if not log.exists():
        return None
    records = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    if not records:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    terms = [t for t in TERMS if any(t in r for r in records)]
    cols = min(len(terms), 4)
    rows = -(-len(terms) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3 * rows), squeeze=False)
    for ax, term in zip(axes.flat, terms):
        steps = [r["step"] for r in records if term in r]
        values = [r[term] for r in records if term in r]
        ax.plot(steps, values, lw=1)
        ax.set_title(term)
        ax.set_xlabel("step")
        if min(values) > 0:
            ax.set_yscale("log")
        if phase_change:
            ax.axvline(phase_change, color="grey", ls="--", lw=0.8)
    for ax in list(axes.flat)[len(terms):]:
        ax.axis("off")
    fig.suptitle(f"{log.parent.name}: training losses (dashed: pretrain -> refine)")
    fig.tight_layout()
    tmp = out.with_name(out.name + ".tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(out)
    return out
