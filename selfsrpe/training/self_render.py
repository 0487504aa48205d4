"""Self-renders: the category prior, stretched, posed and seen from the camera — with a known pose.

The render_pose term needs partial clouds whose pose is known. Training may pose and render the
category priors itself (knowledge of the prior, not ground truth: DESIGN.md's boundary), so each
render draws

- a shape: the prior stretched per axis (``RenderConfig.stretch``, instances differ from the
  prior) and re-normalised to the NOCS convention (bounding-box centre at the origin, diagonal 1);
- a pose borrowed from a real observed instance of the category: its cloud's centroid and RMS
  radius place and size the render, and its view's up axis orients it (upright, any yaw, a small
  tilt; a ``1 - upright_fraction`` share gets a uniformly random rotation);
- the camera's view of it: back faces culled by the prior's normals, then a point z-buffer
  (``pose_score.visible_mask``), then depth noise that grows with z^2 and a few points moved along
  their rays (mask noise at object borders).

Frames: camera frame (OpenCV), metres; ``p_cam = s R x + t`` for x in the NOCS frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from selfsrpe.geometry.transforms import axis_angle_to_matrix
from selfsrpe.model.pose_score import visible_mask
from selfsrpe.registration.preprocess import median_spacing
from selfsrpe.registration.visibility import prior_normals
from selfsrpe.training.config import RenderConfig
from selfsrpe.training.observed import ObservedInstance


@dataclasses.dataclass
class SelfRender:
    """A rendered partial view: points, normals (n, 3) camera frame; its pose R (3, 3), t (3,) m, s m;
    and the rendered shape (M, 3) in the NOCS frame (the diffusion target of the render)."""

    points: np.ndarray
    normals: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    shape: np.ndarray


class PriorRenderer:
    """Renders the priors of a pool; the priors' outward normals are computed once per category."""

    def __init__(self, priors: dict[str, np.ndarray], config: RenderConfig):
        self.config = config
        self.priors, self.normals = {}, {}
        for category, prior in sorted(priors.items()):
            prior = np.asarray(prior, np.float64)
            tree = cKDTree(prior)
            self.priors[category] = prior
            self.normals[category] = prior_normals(prior, tree, median_spacing(tree, prior))

    def stretched(self, category: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(Nr, 3) the prior stretched per axis and re-normalised (NOCS convention), and its normals."""
        low, high = self.config.stretch
        d = rng.uniform(low, high, 3)
        shape = self.priors[category] * d
        lo, hi = shape.min(0), shape.max(0)
        shape = (shape - (lo + hi) / 2) / np.linalg.norm(hi - lo)
        normals = self.normals[category] / d
        return shape, normals / np.linalg.norm(normals, axis=1, keepdims=True)

    def rotation(self, up: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(3, 3) NOCS -> camera: upright (NOCS y along ``up``) with a random yaw and tilt, or random."""
        if rng.random() >= self.config.upright_fraction:
            return Rotation.random(random_state=rng).as_matrix()
        a = np.cross(up, rng.normal(size=3))
        a /= np.linalg.norm(a)
        R = np.stack([a, up, np.cross(a, up)], axis=1)  # columns: images of e_x, e_y, e_z
        axis = rng.normal(size=3)
        tilt = axis_angle_to_matrix(axis / np.linalg.norm(axis), np.radians(self.config.tilt_deg) * rng.random())
        return tilt @ R

    def _visible(self, shape: np.ndarray, normals: np.ndarray, R: np.ndarray, t: np.ndarray, s: float) -> np.ndarray:
        posed = s * shape @ R.T + t
        facing = ((normals @ R.T) * posed).sum(1) < 0
        mask = visible_mask(torch.as_tensor(posed[facing])[None, None], torch.tensor([[s]], dtype=torch.float64),
                            self.config.grid_cells, self.config.depth_tolerance)[0, 0].numpy()
        return np.flatnonzero(facing)[mask]

    def render(self, category: str, anchor: ObservedInstance, num_points: int, rng: np.random.Generator) -> SelfRender:
        """A partial view of the stretched prior posed like ``anchor`` (a real instance of ``category``)."""
        shape, normals = self.stretched(category, rng)
        R = self.rotation(anchor.up, rng)
        centroid = anchor.points.mean(0).astype(np.float64)
        radius = float(np.sqrt(((anchor.points - centroid) ** 2).sum(1).mean()))
        ray = centroid / np.linalg.norm(centroid)
        s = 2.2 * radius
        for _ in range(2):  # size the render so that its visible cloud has the anchor's RMS radius
            t = centroid + ray * 0.15 * s
            seen = self._visible(shape, normals, R, t, s)
            seen_points = s * shape[seen] @ R.T + t
            rms = float(np.sqrt(((seen_points - seen_points.mean(0)) ** 2).sum(1).mean()))
            s *= radius / max(rms, 1e-6)
        s *= rng.uniform(0.9, 1.1)
        t = centroid + ray * 0.15 * s
        seen = self._visible(shape, normals, R, t, s)
        if len(seen) > num_points:
            seen = seen[rng.choice(len(seen), num_points, replace=False)]
        points = s * shape[seen] @ R.T + t
        rays = points / np.linalg.norm(points, axis=1, keepdims=True)
        z = points[:, 2:3]
        points = points + rays * self.config.depth_noise * z**2 * rng.normal(size=(len(points), 1))
        outliers = rng.random(len(points)) < self.config.outlier_fraction
        points[outliers] += rays[outliers] * rng.uniform(-1, 1, (int(outliers.sum()), 1)) * self.config.outlier_depth
        n_cam = normals[seen] @ R.T
        n_cam *= -np.sign((n_cam * points).sum(1, keepdims=True) + 1e-12)  # face the camera, as simgen's do
        return SelfRender(points.astype(np.float32), n_cam.astype(np.float32), R, t, float(s), shape)
