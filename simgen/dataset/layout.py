"""Paths of a dataset directory (see README.md, "Dataset format").

    DIR/manifest.json                   recipe, seed, runs and versions, per-scene checksums and statistics
    DIR/observations/scene_NNNNNN.npz   what a trainer may read
    DIR/priors/<category>.npy           category shape priors (Nr, 3) float32, NOCS frame
    DIR/ground_truth/scene_NNNNNN.npz   poses, sizes, visibility: evaluation only
    DIR/ground_truth/assets/<id>.npz    instance meshes and dense canonical points: evaluation only
    DIR/previews/scene_NNNNNN.png       pictures
"""

from __future__ import annotations

from pathlib import Path

MANIFEST = "manifest.json"
OBSERVATIONS = "observations"
GROUND_TRUTH = "ground_truth"
PRIORS = "priors"
PREVIEWS = "previews"


def scene_name(index: int) -> str:
    return f"scene_{index:06d}"


def scene_index(name: str) -> int:
    return int(Path(name).stem.split("_")[1])


def observation_path(root: Path, index: int) -> Path:
    return Path(root) / OBSERVATIONS / f"{scene_name(index)}.npz"


def ground_truth_path(root: Path, index: int) -> Path:
    return Path(root) / GROUND_TRUTH / f"{scene_name(index)}.npz"


def gt_asset_path(root: Path, asset_id: str) -> Path:
    return Path(root) / GROUND_TRUTH / "assets" / f"{asset_id}.npz"


def prior_path(root: Path, category: str) -> Path:
    return Path(root) / PRIORS / f"{category}.npy"


def preview_path(root: Path, index: int) -> Path:
    return Path(root) / PREVIEWS / f"{scene_name(index)}.png"
