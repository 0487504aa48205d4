"""Pictures of what the network does with one instance: the points each pyramid stage keeps,
the seed points the prior is placed at, and the pose hypotheses' spread.

Frame: the encoder's normalised observed frame (centred on the cloud's centroid, divided by its
RMS radius, camera axes), so every stage of every instance is drawn at the same scale.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from selfsrpe.data.batching import InstanceBatch  # noqa: E402
from selfsrpe.model.network import Hypotheses, normalise_clouds  # noqa: E402
from selfsrpe.model.transformer import EncoderOutput  # noqa: E402


def _scatter(ax, xyz: np.ndarray, **kw) -> None:
    # Camera frame (x right, y down, z forward) drawn with z into the page and y up on screen.
    ax.scatter(xyz[:, 0], xyz[:, 2], -xyz[:, 1], **kw)


def draw_pyramid(batch: InstanceBatch, encoded: EncoderOutput, instance: int, path: str | Path,
                 hypotheses: Hypotheses | None = None, shape_guided: bool = True, title: str = "") -> Path:
    """One panel per stage: the stage's input points (grey), the points it keeps and the seeds.

    With ``shape_guided`` the kept points are split by SGS criterion: the first half (smallest
    summed feature distance to the prior) and the second (largest attention from the prior).
    With ``hypotheses`` a last panel shows the 60 rotation hypotheses as the images of the
    NOCS y axis (up) on the unit sphere (at initialisation they are the group's own rotations,
    which send y to 30 directions, two elements each).
    """
    path = Path(path)
    xyz, _, _ = normalise_clouds(batch.points, batch.mask)
    stages = encoded.stages
    panels = len(stages) + (hypotheses is not None)
    fig = plt.figure(figsize=(3.6 * panels, 3.8), dpi=90)
    points, valid = xyz[instance], batch.mask[instance]
    full = points[valid].detach().numpy()
    lo, hi = full.min(0), full.max(0)
    centre, half_width = (lo + hi) / 2, (hi - lo).max() / 2 * 1.05
    limits = [(c - half_width, c + half_width) for c in centre]  # one cube for every stage panel
    for s, stage in enumerate(stages):
        ax = fig.add_subplot(1, panels, s + 1, projection="3d")
        inp = points[valid].detach().numpy()
        _scatter(ax, inp, s=2, c="0.75", label=f"input ({len(inp)})")
        kept = stage.xyz[instance][stage.mask[instance]].detach().numpy()
        half = stage.kept.shape[1] // 2
        if shape_guided:
            first = stage.xyz[instance, :half][stage.mask[instance, :half]].detach().numpy()
            second = stage.xyz[instance, half:][stage.mask[instance, half:]].detach().numpy()
            _scatter(ax, first, s=8, c="tab:blue", label="kept: feature distance")
            _scatter(ax, second, s=8, c="tab:orange", label="kept: prior attention")
        else:
            _scatter(ax, kept, s=8, c="tab:blue", label=f"kept ({len(kept)})")
        if stage.seeds is not None:
            _scatter(ax, stage.seeds[instance].detach().numpy(), s=6, c="tab:red", marker="x", label="seeds")
        ax.set_xlim(*limits[0])
        ax.set_ylim(*limits[2])
        ax.set_zlim(-limits[1][1], -limits[1][0])
        ax.set_title(f"stage {s + 1}: {len(kept)} points", fontsize=9)
        ax.set_xlabel("x")
        ax.set_ylabel("z")
        ax.set_zlabel("-y")
        if s == 0:
            ax.legend(fontsize=6, loc="upper left")
        points, valid = stage.xyz[instance], stage.mask[instance]
    if hypotheses is not None:
        ax = fig.add_subplot(1, panels, panels, projection="3d")
        up = hypotheses.rotations[instance][:, :, 1].detach().numpy()  # R e_y for every hypothesis
        _scatter(ax, up, s=10, c="tab:green", label="R e_y of the 60 hypotheses")
        ax.set_title("rotation hypotheses", fontsize=9)
        ax.legend(fontsize=6, loc="upper left")
    fig.suptitle(title or f"instance {instance}", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def parameter_table(model: torch.nn.Module, depth: int = 2) -> list[tuple[str, int, int]]:
    """(module path, parameters, trainable parameters) for every module ``depth`` levels down."""
    rows: dict[str, list[int]] = {}
    for name, p in model.named_parameters():
        key = ".".join(name.split(".")[:depth])
        row = rows.setdefault(key, [0, 0])
        row[0] += p.numel()
        row[1] += p.numel() if p.requires_grad else 0
    return [(k, v[0], v[1]) for k, v in rows.items()]
