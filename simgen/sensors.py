"""Sensor models: depth corruption and detector-like mask noise.

``clean`` returns the rendered depth unchanged. ``kinect`` imitates a structured-light /
active-stereo depth camera: multiplicative gamma noise (mean 1, variance 1/k, as in Dex-Net),
additive spatially correlated Gaussian noise (a coarse Gaussian grid upsampled bilinearly),
missing returns at depth discontinuities, and a few random missing pixels. Mask noise grows or
shrinks each instance's mask by a random number of pixels, as an off-the-shelf detector's masks
bleed or fall short. All randomness comes from the ``rng`` passed in.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from simgen.recipe import SensorConfig


def depth_discontinuities(depth: np.ndarray, threshold: float) -> np.ndarray:
    """(H, W) bool: pixels whose depth differs from a 4-neighbour by more than ``threshold`` m.

    A pixel next to a missing return (depth 0) also counts, so silhouettes are included.
    """
    jump = np.zeros(depth.shape, dtype=bool)
    dv = np.abs(np.diff(depth, axis=0)) > threshold
    du = np.abs(np.diff(depth, axis=1)) > threshold
    jump[1:, :] |= dv
    jump[:-1, :] |= dv
    jump[:, 1:] |= du
    jump[:, :-1] |= du
    return jump


def correlated_gaussian_field(shape: tuple[int, int], cells: int, std: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W) float32 zero-mean noise, correlated over about ``cells`` pixels."""
    h, w = shape
    coarse = rng.normal(0.0, std, size=(h // cells + 2, w // cells + 2)).astype(np.float32)
    field = ndimage.zoom(coarse, cells, order=1)
    return field[:h, :w]


def apply_depth_model(depth: np.ndarray, config: SensorConfig, rng: np.random.Generator) -> np.ndarray:
    """Corrupt a clean (H, W) float32 z-depth image (metres, 0 = no return) per ``config``."""
    if config.depth_model == "clean":
        return depth.copy()
    if config.depth_model != "kinect":
        raise ValueError(f"unknown depth model {config.depth_model!r}; accepted: clean, kinect")
    valid = depth > 0
    edges = depth_discontinuities(depth, config.discontinuity_threshold)
    k = config.gamma_shape
    noisy = depth * rng.gamma(k, 1.0 / k, size=depth.shape).astype(np.float32)
    noisy += correlated_gaussian_field(depth.shape, config.correlated_noise_cells, config.correlated_noise_std, rng)
    dropped = (edges & (rng.random(depth.shape) < config.edge_dropout)) | (rng.random(depth.shape) < config.random_dropout)
    keep = valid & ~dropped & (noisy > 0)
    return np.where(keep, noisy, 0.0).astype(np.float32)


def _disk(radius: int) -> np.ndarray:
    r = np.arange(-radius, radius + 1)
    return (r[:, None] ** 2 + r[None, :] ** 2) <= radius**2


def apply_mask_noise(
    instance_ids: np.ndarray, depth: np.ndarray, max_pixels: int, rng: np.random.Generator
) -> np.ndarray:
    """Detector-like instance masks: each mask eroded or dilated by up to ``max_pixels``.

    Dilated masks may bleed over the background and neighbours; where grown masks overlap,
    the nearer instance (smaller median depth) wins, as its mask would be on top.

    Args:
        instance_ids: (H, W) int32 clean id image, 0 = background.
        depth: (H, W) float32 depth used to order overlapping masks.
    Returns:
        (H, W) int32 noisy id image.
    """
    if max_pixels == 0:
        return instance_ids.copy()
    ids = [i for i in np.unique(instance_ids) if i != 0]
    masks = []
    for i in ids:
        clean = instance_ids == i
        mask = clean
        radius = int(rng.integers(-max_pixels, max_pixels + 1))
        if radius > 0:
            mask = ndimage.binary_dilation(mask, structure=_disk(radius))
        elif radius < 0:
            mask = ndimage.binary_erosion(mask, structure=_disk(-radius))
        own_depth = depth[clean]
        order_depth = float(np.median(own_depth)) if np.any(own_depth > 0) else np.inf
        masks.append((order_depth, i, mask))
    out = np.zeros_like(instance_ids)
    for _, i, mask in sorted(masks, key=lambda m: -m[0]):  # far first, near painted last
        out[mask] = i
    return out
