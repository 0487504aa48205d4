"""Pictures of a generated scene: colour (when the dataset has it), depth, instance masks and
partial clouds by category (in their points' own colours when the dataset has them) (PNG)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from simgen import CATEGORIES  # noqa: E402
from simgen.dataset.observation_reader import ObservationReader  # noqa: E402

CATEGORY_COLOURS = dict(zip(CATEGORIES, plt.get_cmap("tab10").colors[: len(CATEGORIES)]))


def _instance_colours(mask: np.ndarray) -> np.ndarray:
    """(H, W, 3) float RGB: background dark grey, each instance its own colour."""
    palette = np.asarray(plt.get_cmap("tab20").colors)
    rgb = np.full(mask.shape + (3,), 0.15)
    for i in np.unique(mask):
        if i:
            rgb[mask == i] = palette[(i - 1) % len(palette)]
    return rgb


def draw_scene_preview(reader: ObservationReader, index: int, path: Path, view: int = 0) -> Path:
    """Write a PNG of one view of scene ``index``: colour (if any), depth, instance masks, partial clouds."""
    obs = reader.scene(index).views[view]
    has_rgb = obs.rgb is not None
    panels = 3 + has_rgb
    fig = plt.figure(figsize=(5 * panels, 4.6), dpi=90)
    if has_rgb:
        ax = fig.add_subplot(1, panels, 1)
        ax.imshow(obs.rgb)
        ax.set_title(f"scene {index} view {view}: colour")
        ax.axis("off")
    ax = fig.add_subplot(1, panels, 1 + has_rgb)
    depth = np.where(obs.depth > 0, obs.depth, np.nan)
    # Stretch the colours over the objects and the table around them, not the far floor.
    near = obs.depth[(obs.instance_mask > 0) & (obs.depth > 0)]
    vmin, vmax = (np.percentile(near, 1) - 0.05, np.percentile(near, 99) + 0.3) if near.size else (None, None)
    im = ax.imshow(depth, cmap="viridis", vmin=vmin, vmax=vmax)
    fig.colorbar(im, ax=ax, fraction=0.035, label="z-depth (m)")
    ax.set_title(f"scene {index} view {view}: depth (white = no return)")
    ax.axis("off")

    ax = fig.add_subplot(1, panels, 2 + has_rgb)
    ax.imshow(_instance_colours(obs.instance_mask))
    for k, iid in enumerate(obs.instance_ids):
        u0, v0, u1, v1 = obs.bbox_2d[k]
        ax.text((u0 + u1) / 2, (v0 + v1) / 2, f"{iid}:{obs.categories[k]}", color="white", fontsize=7, ha="center",
                bbox=dict(facecolor="black", alpha=0.5, pad=1, lw=0))
    ax.set_title(f"observed instance masks ({len(obs.instance_ids)} instances)")
    ax.axis("off")

    ax = fig.add_subplot(1, panels, 3 + has_rgb, projection="3d")
    for k, cat in enumerate(obs.categories):
        p = obs.points[k]
        style = dict(c=obs.point_rgb[k] / 255.0) if obs.point_rgb is not None else dict(color=CATEGORY_COLOURS[str(cat)])
        ax.scatter(p[:, 0], p[:, 2], -p[:, 1], s=0.6, **style,
                   label=str(cat) if str(cat) not in [str(c) for c in obs.categories[:k]] and not has_rgb else None)
    if len(obs.categories):
        allp = obs.points.reshape(-1, 3)
        lo, hi = np.percentile(allp, 2, axis=0), np.percentile(allp, 98, axis=0)  # robust to mask bleed
        centre, half = (lo + hi) / 2, (hi - lo).max() / 2 + 0.02
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[2] - half, centre[2] + half)
        ax.set_zlim(-centre[1] - half, -centre[1] + half)
        if not has_rgb:
            ax.legend(loc="upper left", fontsize=7, markerscale=8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_zlabel("-y (m)")
    ax.view_init(elev=20, azim=-70)
    ax.set_title("partial clouds (camera frame), point colours" if has_rgb else "partial clouds (camera frame) by category")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
