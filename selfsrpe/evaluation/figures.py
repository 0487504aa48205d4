"""Pictures of an evaluation: mAP curves (as in the NOCS paper) and per-scene overlays."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from simgen.camera import project  # noqa: E402

#: Box edges as pairs of corner indices, for corners in the order of ``box_corners_local``.
_EDGES = [(0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7)]


def box_corners_local(size: np.ndarray) -> np.ndarray:
    """(8, 3) corners of a centred box with extents ``size``; index bits are (x, y, z) signs."""
    signs = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], dtype=float) * 2 - 1
    return signs * (np.asarray(size, float) / 2)


def _camera_corners(rotation, translation, scale, size) -> np.ndarray:
    return (scale * box_corners_local(size)) @ np.asarray(rotation).T + np.asarray(translation)


def plot_ap_curves(thresholds: dict[str, np.ndarray], curves: dict[str, dict[str, np.ndarray]], path: Path,
                   title: str) -> Path:
    """AP (%) against 3D IoU, rotation and translation thresholds; one line per category + mean.

    Args:
        thresholds: {"iou": (Ti,) in [0, 1], "rotation": (Tr,) degrees, "translation": (Tt,) cm}.
        curves: category (and "mean") -> same keys -> AP values in percent, same lengths.
    """
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), dpi=90)
    labels = {"iou": "3D IoU threshold (%)", "rotation": "rotation threshold (°)", "translation": "translation threshold (cm)"}
    for ax, key in zip(axes, ("iou", "rotation", "translation")):
        x = thresholds[key] * (100 if key == "iou" else 1)
        for name, c in curves.items():
            style = dict(color="black", lw=2.5, ls="--") if name == "mean" else dict(lw=1.5)
            ax.plot(x, c[key], label=name, **style)
        ax.set_xlabel(labels[key])
        ax.set_ylabel("AP (%)")
        ax.set_ylim(0, 101)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def draw_scene_overlay(depth: np.ndarray, K: np.ndarray, predictions: list, ground_truth: list, path: Path,
                       title: str, gt_shapes: dict[int, np.ndarray]) -> Path:
    """Depth with ground-truth (green) and predicted (red) 3D boxes, and shapes side by side.

    ``predictions`` are InstanceEstimates, ``ground_truth`` InstanceGroundTruths of one view;
    ``gt_shapes`` maps instance id -> (M, 3) ground-truth canonical points.
    """
    n = max(len(predictions), 1)
    fig = plt.figure(figsize=(6 + 2.2 * min(n, 6), 5), dpi=90)
    grid = fig.add_gridspec(2, 3 + min(n, 6), width_ratios=[1] * 3 + [0.75] * min(n, 6))
    ax = fig.add_subplot(grid[:, :3])
    ax.imshow(np.where(depth > 0, depth, np.nan), cmap="gray")
    h, w = depth.shape
    for items, colour in ((ground_truth, "lime"), (predictions, "red")):
        for it in items:
            corners = _camera_corners(it.rotation, it.translation, it.scale, it.size)
            if np.any(corners[:, 2] <= 0.01):
                continue
            uv = project(corners, K)
            for a, b in _EDGES:
                ax.plot(uv[[a, b], 0], uv[[a, b], 1], color=colour, lw=1.2)
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_title(f"{title}  (green: ground truth, red: prediction)", fontsize=9)
    ax.axis("off")
    for k, pred in enumerate(predictions[:6]):
        for row, (pts, label) in enumerate(((pred.shape, "predicted"), (gt_shapes.get(pred.instance_id), "truth"))):
            sub = fig.add_subplot(grid[row, 3 + k], projection="3d")
            if pts is not None:
                sub.scatter(pts[:, 0], pts[:, 2], pts[:, 1], s=0.3, color="red" if row == 0 else "green")
            sub.set_xlim(-0.5, 0.5)
            sub.set_ylim(-0.5, 0.5)
            sub.set_zlim(-0.5, 0.5)
            sub.set_axis_off()
            sub.set_title(f"{pred.category} #{pred.instance_id}\n{label}", fontsize=7)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
