"""Classical baseline: multi-start, visibility-aware scaled ICP of the category prior.

What a user would pick instead of a network: register the category shape prior (NOCS frame)
to an instance's partial cloud (camera frame) with a similarity transform
``p_cam = s * R @ p_nocs + t`` and report the prior's box and points as size and shape (the
baseline does not deform the shape). It reads only the observation and the priors.

Method (hypotheses batched as (H, N, 3) numpy arrays; one cKDTree per prior, built once):

1. **Clean-up.** Each cloud point is moved along its viewing ray onto the plane of its
   neighbours (depth noise is mostly along the ray); missing normals are estimated.
2. **Starts.** The 60 rotations of the icosahedral group (``selfsrpe.geometry.rotation_group``),
   optionally times rotations about the NOCS y axis (``yaw_offsets_deg``). Scale from the
   cloud's robust extent. Translation: a partial cloud's centroid lies on the near surface, not
   at the object centre, so each start puts the centroid of *its own camera-visible points*
   (a z-buffer over the projected prior points) on the cloud centroid.
3. **Coarse ICP** of every start on farthest-point subsets of cloud and prior: cloud -> prior
   nearest neighbours (valid whatever the partiality), trimmed to the closest
   ``trim_fraction``, one damped Gauss-Newton similarity step per iteration.
4. **Expansion.** Around the best distinct coarse hypotheses, the discrete look-alikes are
   tried too: the prior's own approximate self-symmetries (found once per prior by registering
   it to itself: the laptop's base/lid swap, a mug turned about its body) and generic box
   ambiguities (30° yaws, upside down, lying on a side).
5. **Fine ICP** of the ``top_k`` best distinct hypotheses on the whole cloud, in both
   directions: cloud -> visible prior and visible prior -> cloud, the latter being what fixes
   scale and position along the viewing ray.
6. **Selection** by a partiality-aware Chamfer cost (metres): the truncated mean surface
   distance cloud -> visible prior, plus ``visibility_weight`` times the truncated mean distance
   from the prior points the camera would see to the cloud (a prior that sticks out where
   nothing was observed, or is too large, pays). With the depth image (``estimate_view``),
   prior points behind a nearer observed surface are occluded, not missing, and cost nothing.

Visibility of prior points (for the start placement, the cloud -> prior matching and the
cost) is back-face culling with the prior's outward normals, estimated once per prior and
oriented by visibility votes from many directions, followed by a point z-buffer: culling is
what keeps thin parts apart (both faces of a laptop lid are never visible together).

Distances and residuals are *surface* distances: the offset along the cloud normal, plus the
tangential offset only beyond the point spacing of the sampled side. Plain point-to-point
distances to a sparse point set are biased: a shrunken prior is denser, so it looks closer.
Steps combine point-to-plane residuals (fast sliding along flat faces) with point-to-point ones
for pairs beyond that spacing (silhouettes, which carry the size).

Scale is clamped to ``scale_bounds`` times the cloud's extent (looser when the cloud touches
the image border, where the object may continue out of view), so it can neither collapse nor
explode. Confidence: ``score = exp(-cost / (confidence_scale * s))``. The one random choice, the
start of the cloud's farthest-point subsampling, comes from the instance's own Generator
(``SeedSequence([seed, scene_index, view_index, instance_id])``, ``selfsrpe.randomness``), so an
estimate does not depend on the other instances or scenes estimated before it. Prior preparation
(normals, self-symmetries, subsets) is a fixed function of the prior, cached by content.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from selfsrpe.data.clouds import distinct_point_indices
from selfsrpe.estimators.base import InstanceEstimate, PerViewEstimator
from selfsrpe.geometry.rotation_group import icosahedral_group
from selfsrpe.geometry.transforms import rotation_about_y, rotation_angle, rotation_vector_to_matrix, skew
from simgen import CATEGORIES, Y_SYMMETRIC_CATEGORIES
from simgen.assets.library import farthest_point_sample
from simgen.config import ConfigError, as_plain_dict, load_dataclass, load_yaml_mapping


@dataclasses.dataclass(frozen=True)
class IcpConfig:
    """Settings of ``IcpEstimator`` (defaults in one place). Fractions are of the scale s.

    Attributes:
        num_start_rotations: icosahedral rotations that seed hypotheses (1-60; fewer are a
            farthest-point subset of the group). The main speed/accuracy knob with ``iterations``.
        yaw_offsets_deg: rotations about the NOCS y axis composed with every start (0 = none).
        coarse_points: cloud points used by the coarse stage (farthest-point subset).
        coarse_prior_points: prior points used by the coarse stage (farthest-point subset).
        coarse_iterations: coarse ICP iterations for every start.
        expand_best: the best distinct coarse hypotheses expanded by the look-alike rotations;
            0 disables the expansion.
        expand_iterations: coarse ICP iterations for the expanded hypotheses.
        box_expansions: include the 40 generic box ambiguities in the expansion.
        num_self_symmetries: include this many approximate self-symmetries of the prior.
        top_k: distinct hypotheses refined by the fine stage.
        iterations: fine ICP iterations (whole cloud, both directions; stops early once converged;
            after a third of them only the better half of the hypotheses goes on).
        trim_fraction: fraction of correspondences kept per direction in ICP (the closest).
        point_weight: weight of point-to-point residuals for pairs beyond the point spacing
            (the others get 5 % of it, to keep every step well posed).
        visibility_weight: weight of the visible-prior -> cloud term, in the cost and in ICP.
        truncation: visible-prior -> cloud pairs farther apart than this are left out of ICP.
        score_truncation: distances in the cost are capped at this.
        scale_bounds: allowed scale, as multiples of the cloud's robust extent.
        truncated_scale_bound: the upper bound instead when the cloud touches the image border
            (known only with the depth image).
        init_scale_ratio: initial scale as a multiple of the cloud's robust extent.
        visibility_cell: z-buffer cell size, in prior point spacings.
        visibility_tolerance: depth tolerance of the z-buffer, in cells (back faces are culled
            by the prior's normals first, so it only has to absorb sloped surfaces).
        occlusion_margin: metres; a prior point this far behind the observed depth at its pixel
            is occluded (only with the depth image, ``estimate_view``).
        denoise_neighbours: neighbours of the along-ray denoising (0 disables it).
        confidence_scale: cost (as a fraction of the scale) at which the score is 1/e.
        symmetric_categories: categories whose hypotheses that differ only by a turn about the
            NOCS y axis are duplicates (when choosing distinct hypotheses); by default
            ``simgen.Y_SYMMETRIC_CATEGORIES``, the one list of them.
        seed: the base of every instance's seed sequence (with scene, view and instance id).
        workers: threads for the nearest-neighbour queries.
    """

    num_start_rotations: int = 60
    yaw_offsets_deg: tuple[float, ...] = (0.0,)
    coarse_points: int = 256
    coarse_prior_points: int = 512
    coarse_iterations: int = 15
    expand_best: int = 2
    expand_iterations: int = 10
    box_expansions: bool = True
    num_self_symmetries: int = 8
    top_k: int = 6
    iterations: int = 20
    trim_fraction: float = 0.9
    point_weight: float = 1.0
    visibility_weight: float = 1.0
    truncation: float = 0.15
    score_truncation: float = 0.15
    scale_bounds: tuple[float, float] = (0.8, 2.5)
    truncated_scale_bound: float = 4.0
    init_scale_ratio: float = 1.1
    visibility_cell: float = 2.5
    visibility_tolerance: float = 3.0
    occlusion_margin: float = 0.01
    denoise_neighbours: int = 16
    confidence_scale: float = 0.05
    symmetric_categories: tuple[str, ...] = tuple(sorted(Y_SYMMETRIC_CATEGORIES))
    seed: int = 0
    workers: int = 2

    def __post_init__(self) -> None:
        # Direct construction may pass lists; YAML goes through the typed loader (``from_dict``).
        object.__setattr__(self, "yaw_offsets_deg", tuple(float(a) for a in self.yaw_offsets_deg))
        object.__setattr__(self, "scale_bounds", tuple(float(b) for b in self.scale_bounds))
        object.__setattr__(self, "symmetric_categories", tuple(str(c) for c in self.symmetric_categories))
        if not 1 <= self.num_start_rotations <= 60:
            raise ConfigError(f"num_start_rotations = {self.num_start_rotations}: accepted 1..60")
        if not self.yaw_offsets_deg:
            raise ConfigError("yaw_offsets_deg: accepted a non-empty list of angles (0 for none)")
        if not 0.0 < self.trim_fraction <= 1.0:
            raise ConfigError(f"trim_fraction = {self.trim_fraction}: accepted (0, 1]")
        if len(self.scale_bounds) != 2 or not 0.0 < self.scale_bounds[0] <= self.scale_bounds[1]:
            raise ConfigError(f"scale_bounds = {self.scale_bounds}: accepted (low, high) with 0 < low <= high")
        unknown = sorted(set(self.symmetric_categories) - set(CATEGORIES))
        if unknown:
            raise ConfigError(f"symmetric_categories: unknown {unknown}; accepted {list(CATEGORIES)}")
        for key in ("coarse_points", "coarse_prior_points", "top_k"):
            if getattr(self, key) < 1:
                raise ConfigError(f"{key} = {getattr(self, key)}: accepted >= 1")
        for key in ("coarse_iterations", "expand_iterations", "iterations", "expand_best", "num_self_symmetries",
                    "denoise_neighbours", "point_weight", "visibility_weight", "seed"):
            if getattr(self, key) < 0:
                raise ConfigError(f"{key} = {getattr(self, key)}: accepted >= 0")
        for key in ("truncation", "score_truncation", "init_scale_ratio", "visibility_cell", "visibility_tolerance",
                    "confidence_scale", "truncated_scale_bound", "workers"):
            if not getattr(self, key) > 0:
                raise ConfigError(f"{key} = {getattr(self, key)}: accepted > 0")

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None, where: str = "icp config") -> "IcpConfig":
        """Build from a (YAML) mapping with the shared typed loader (``simgen.config``): unknown
        keys and wrongly typed values are errors naming ``where`` and the key."""
        try:
            return load_dataclass(cls, dict(values or {}), where)
        except ConfigError as exc:  # value checks in __post_init__ do not know the file
            if str(exc).startswith(where):
                raise
            raise ConfigError(f"{where}: {exc}") from None


def load_icp_config(path: str | Path) -> IcpConfig:
    """Read an ``IcpConfig`` from YAML (any subset of its fields; the rest keep their defaults).
    Errors name the file and the key."""
    return IcpConfig.from_dict(load_yaml_mapping(path), str(path))


# -- rotations -------------------------------------------------------------------------------


def _start_rotations(num: int, yaw_offsets_deg: tuple[float, ...]) -> np.ndarray:
    """(num * len(yaws), 3, 3) starts R_g @ R_y(a): a farthest-point subset of the group, times yaws."""
    group = icosahedral_group()
    chosen = [0]
    dist = group.geodesic(0, np.arange(group.order))
    while len(chosen) < min(num, group.order):
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, group.geodesic(nxt, np.arange(group.order)))
    base = group.rotations[np.sort(chosen)]
    yaws = rotation_about_y(np.radians(yaw_offsets_deg))
    return np.einsum("gij,yjk->gyik", base, yaws).reshape(-1, 3, 3)


def _box_expansions() -> np.ndarray:
    """(40, 3, 3) NOCS-frame rotations E tried as R @ E around a good hypothesis R.

    The discrete confusions of box-like shapes: 12 yaws about y in 30° steps (a mug handle),
    the same upside down (Rx(180°) after the yaw), and the 16 axis-aligned 90° rotations that lay
    y on ±x or ±z (a camera or laptop taken for a box lying on another face).
    """
    flip = np.diag([1.0, -1.0, -1.0])
    yaws = rotation_about_y(np.radians(np.arange(0, 360, 30)))
    out = list(yaws) + list(yaws @ flip)
    for perm in ((1, 0, 2), (0, 2, 1), (2, 1, 0), (1, 2, 0), (2, 0, 1)):
        for signs in np.ndindex(2, 2, 2):
            M = np.zeros((3, 3))
            M[np.arange(3), perm] = 1.0 - 2.0 * np.asarray(signs)
            if np.linalg.det(M) > 0 and abs(M[1, 1]) < 0.5:
                out.append(M)
    return np.stack(out)


def _distinct(order, R, t, s, count: int, symmetric: bool, angle: float = np.radians(15.0),
              offset: float = 0.1) -> np.ndarray:
    """Greedy non-maximum suppression over hypotheses taken in ``order``.

    Keeps up to ``count`` hypotheses that each differ from all kept ones by more than ``angle``
    (between the y axes when ``symmetric``) or by more than ``offset`` times the scale in
    translation.
    """
    kept: list[int] = []
    for i in order:
        duplicate = False
        for j in kept:
            if np.linalg.norm(t[i] - t[j]) > offset * s[j]:
                continue
            if symmetric:
                a = np.arccos(np.clip(R[i][:, 1] @ R[j][:, 1], -1.0, 1.0))
            else:
                a = rotation_angle(R[i].T @ R[j])
            if a < angle:
                duplicate = True
                break
        if not duplicate:
            kept.append(int(i))
            if len(kept) == count:
                break
    return np.asarray(kept, dtype=np.int64)


# -- point-set helpers -----------------------------------------------------------------------


def _median_spacing(tree: cKDTree, points: np.ndarray) -> float:
    nn, _ = tree.query(points, k=2)
    return float(max(np.median(nn[:, 1]), 1e-9))


def _cloud_normals(P: np.ndarray, normals: np.ndarray | None, k: int = 16) -> np.ndarray:
    """(M, 3) unit normals of camera-frame cloud P, facing the camera; invalid ones re-estimated."""
    if normals is not None:
        n = np.array(normals, dtype=np.float64)
        norm = np.linalg.norm(n, axis=1)
        bad = ~np.isfinite(norm) | (norm < 0.5)
    else:
        n = np.zeros_like(P)
        bad = np.ones(len(P), dtype=bool)
    if bad.any():
        _, idx = cKDTree(P).query(P[bad], k=min(k, len(P)))
        nb = P[idx] - P[idx].mean(axis=1, keepdims=True)
        _, _, vt = np.linalg.svd(nb, full_matrices=False)
        n[bad] = vt[:, 2]
        norm = np.linalg.norm(n, axis=1)
    n = n / np.maximum(norm, 1e-12)[:, None]
    n[(n * P).sum(axis=1) > 0] *= -1.0
    return n


def _denoise_along_rays(P: np.ndarray, N: np.ndarray, k: int) -> np.ndarray:
    """Move each point along its viewing ray onto the plane (centroid, normal) of its k neighbours.

    One moving-least-squares projection step; the shift is capped at twice the neighbourhood's
    own spread along the normal, so clean clouds barely move and edges are not dragged.
    """
    if k < 3 or len(P) < k:
        return P
    _, idx = cKDTree(P).query(P, k=k)
    nb = P[idx]
    c = nb.mean(axis=1)
    ray = P / np.maximum(np.linalg.norm(P, axis=1, keepdims=True), 1e-9)
    off = ((P - c) * N).sum(axis=1)
    dn = (ray * N).sum(axis=1)
    dn = np.where(np.abs(dn) < 0.3, np.where(dn < 0, -0.3, 0.3), dn)  # grazing rays: bounded step
    spread = np.sqrt((((nb - c[:, None]) * N[:, None]) ** 2).sum(axis=2).mean(axis=1))
    step = np.clip(-off / dn, -2.0 * spread - 1e-5, 2.0 * spread + 1e-5)
    return P + step[:, None] * ray


def _robust_extent(points: np.ndarray) -> float:
    """Diagonal (metres) of the principal-axis box of the central 96 % of the cloud per axis."""
    centred = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    lo, hi = np.percentile(centred @ vt.T, [2.0, 98.0], axis=0)
    return float(max(np.linalg.norm(hi - lo), 1e-4))


def _surface_distance(e: np.ndarray, n: np.ndarray, radius) -> tuple[np.ndarray, np.ndarray]:
    """Surface distance of offsets e (..., 3) at unit normals n: normal part, plus the tangential
    part beyond ``radius`` (the sampling spacing, broadcastable to e[..., 0]).

    Returns the distance and the tangential excess (both (...,))."""
    en = (e * n).sum(-1)
    et = np.sqrt(np.maximum((e * e).sum(-1) - en * en, 0.0))
    excess = np.maximum(et - radius, 0.0)
    return np.sqrt(en * en + excess * excess), excess


def _trim_weights(dist: np.ndarray, valid: np.ndarray, fraction: float) -> np.ndarray:
    """(H, M) 0/1 weights keeping, per row, the ``fraction`` closest valid correspondences."""
    if fraction >= 1.0:
        return valid.astype(np.float64)
    d = np.where(valid, dist, np.inf)
    count = np.clip((valid.sum(axis=1) * fraction).astype(int), 1, d.shape[1])
    thresh = np.take_along_axis(np.sort(d, axis=1), (count - 1)[:, None], axis=1)
    return (valid & (d <= thresh)).astype(np.float64)


# -- similarity steps ------------------------------------------------------------------------


def _umeyama(src: np.ndarray, dst: np.ndarray, w: np.ndarray):
    """Batched weighted similarity fit ``dst ~ s R src + t`` (closed form).

    Args:
        src, dst: (H, M, 3) corresponding points; w: (H, M) non-negative weights.

    Returns:
        R (H, 3, 3), s (H,), and the weighted means of src and dst (H, 3) (t = mu_d - s R mu_s).
    """
    wn = w / np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
    mu_s = np.einsum("hm,hmi->hi", wn, src)
    mu_d = np.einsum("hm,hmi->hi", wn, dst)
    xs = src - mu_s[:, None]
    xd = dst - mu_d[:, None]
    cov = np.matmul(np.swapaxes(xd * wn[..., None], 1, 2), xs)
    U, S, Vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    d[d == 0] = 1.0
    D = np.ones((len(w), 3))
    D[:, 2] = d
    R = np.matmul(U * D[:, None, :], Vt)
    var_s = np.einsum("hm,hmi,hmi->h", wn, xs, xs)
    return R, (S * D).sum(axis=1) / np.maximum(var_s, 1e-12), mu_s, mu_d


def _plane_step(x, p, n, w_plane, w_point, max_angle: float = 0.35):
    """One damped Gauss-Newton similarity step for batched correspondences (camera frame).

    Minimises sum w_plane (n.(x' - p))^2 + w_point |x' - p|^2 over
    x' = (1 + ds) exp([dw]x) (x - c) + c + dt, c the weighted centroid of x.

    Args:
        x: (H, M, 3) current model points; p: (H, M, 3) their targets; n: (H, M, 3) unit normals
            at the targets; w_plane, w_point: (H, M) weights.

    Returns:
        dR (H, 3, 3), the scale factor 1 + ds (H,), the centre c (H, 3) and dt (H, 3).
    """
    wsum = np.maximum((w_plane + w_point).sum(axis=1, keepdims=True), 1e-12)
    c = ((w_plane + w_point)[..., None] * x).sum(axis=1) / wsum
    a = x - c[:, None]
    e = x - p
    J = np.concatenate([np.cross(a, n), n, (n * a).sum(-1, keepdims=True)], axis=-1)  # (H, M, 7)
    Jw = J * w_plane[..., None]
    A = np.matmul(np.swapaxes(Jw, 1, 2), J)
    b = np.einsum("hmi,hm->hi", Jw, (n * e).sum(-1))
    # Point rows J = [-[a]x, I, a], summed in closed form: sum w [a]x^T [a]x = sum w (|a|^2 I - a a^T),
    # sum w [a]x = [sum w a]x, and [a]x^T a = 0.
    wq = w_point[..., None]
    wa = (wq * a).sum(1)
    waa = (w_point * (a * a).sum(-1)).sum(1)
    Swa = skew(wa)
    A[:, :3, :3] += waa[:, None, None] * np.eye(3) - np.matmul(np.swapaxes(wq * a, 1, 2), a)
    A[:, :3, 3:6] += Swa
    A[:, 3:6, :3] -= Swa
    A[:, 3:6, 3:6] += w_point.sum(1)[:, None, None] * np.eye(3)
    A[:, 6, 6] += waa
    A[:, 3:6, 6] += wa
    A[:, 6, 3:6] += wa
    b[:, :3] += (wq * np.cross(a, e)).sum(1)
    b[:, 3:6] += (wq * e).sum(1)
    b[:, 6] += (w_point * (a * e).sum(-1)).sum(1)
    damp = (1e-6 * np.trace(A, axis1=1, axis2=2) + 1e-12)[:, None, None] * np.eye(7)
    delta = -np.linalg.solve(A + damp, b[..., None])[..., 0]
    dw = delta[:, :3]
    dw = dw * np.minimum(1.0, max_angle / np.maximum(np.linalg.norm(dw, axis=1), 1e-12))[:, None]
    return rotation_vector_to_matrix(dw), 1.0 + np.clip(delta[:, 6], -0.3, 0.3), c, delta[:, 3:6]


def _converged(R, s, t, R_new, s_new, t_new, angle: float = 2e-4, rel: float = 2e-4) -> bool:
    """Whether every hypothesis moved less than ``angle`` radians and ``rel`` times its scale."""
    moved_angle = rotation_angle(np.matmul(np.swapaxes(R, 1, 2), R_new))
    moved = np.maximum(np.linalg.norm(t_new - t, axis=1), np.abs(s_new - s)) / s
    return bool(np.all(moved_angle < angle) and np.all(moved < rel))


# -- models ----------------------------------------------------------------------------------


@dataclasses.dataclass
class _PriorModel:
    """A prior prepared for registration (NOCS frame)."""

    points: np.ndarray  # (N, 3) float64
    normals: np.ndarray  # (N, 3) unit outward normals (estimated; oriented by visibility votes)
    tree: cKDTree
    size: np.ndarray  # (3,) box extents
    spacing: float  # median nearest-neighbour distance
    symmetries: np.ndarray  # (S, 3, 3) approximate self-symmetries E: E q + tau ~ the prior
    symmetry_offsets: np.ndarray  # (S, 3) their translations tau
    coarse: "_PriorModel | None" = None  # a farthest-point subset for the coarse stage


@dataclasses.dataclass
class _Cloud:
    """An observed cloud prepared for registration (camera frame, metres)."""

    points: np.ndarray  # (M, 3)
    normals: np.ndarray  # (M, 3) unit, facing the camera
    tree: cKDTree
    spacing: float


@dataclasses.dataclass
class DepthContext:
    """What ``estimate_view`` adds to a cloud: the view's z-depth image (H, W) and K (3, 3)."""

    depth: np.ndarray
    K: np.ndarray


@dataclasses.dataclass
class IcpResult:
    """The selected hypothesis, and the costs (metres) of all finally refined ones."""

    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    cost: float
    costs: np.ndarray


def _fibonacci_sphere(count: int) -> np.ndarray:
    """(count, 3) nearly uniform unit directions."""
    i = np.arange(count) + 0.5
    z = 1.0 - 2.0 * i / count
    phi = np.pi * (1.0 + 5.0**0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _prior_normals(prior: np.ndarray, tree: cKDTree, spacing: float, k: int = 12, directions: int = 128) -> np.ndarray:
    """(N, 3) outward unit normals of a prior point set (no mesh at hand).

    Directions from a PCA of the k nearest neighbours; orientation by votes: seen from many
    directions (orthographic z-buffers), a point that is front-most faces the viewer. That is
    what keeps thin parts (a laptop lid, a mug wall) apart, where neighbourhood propagation
    would mix the two faces. Points never front-most point away from the centroid.
    """
    _, idx = tree.query(prior, k=min(k, len(prior)))
    nb = prior[idx] - prior[idx].mean(axis=1, keepdims=True)
    _, _, vt = np.linalg.svd(nb, full_matrices=False)
    n = vt[:, 2]
    votes = np.zeros(len(prior))
    cell = 2.0 * spacing
    for d in _fibonacci_sphere(directions):
        a = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(d, a)
        depth = prior @ d  # a viewer looking along +d sees small depths first
        iu = np.floor((prior @ a) / cell).astype(np.int64)
        iv = np.floor((prior @ b) / cell).astype(np.int64)
        key = (iu - iu.min()) * (iv.max() - iv.min() + 1) + (iv - iv.min())
        zmin = np.full(int(key.max()) + 1, np.inf)
        np.minimum.at(zmin, key, depth)
        front = depth <= zmin[key] + 0.5 * spacing
        nd = n[front] @ d
        votes[front] -= nd  # facing the viewer means n . d < 0
    outward = ((prior - prior.mean(axis=0)) * n).sum(axis=1)
    sign = np.where(votes != 0, np.sign(votes), np.where(outward < 0, -1.0, 1.0))
    return n * sign[:, None]


def _near_symmetries(prior: np.ndarray, tree: cKDTree, count: int, symmetric: bool, workers: int,
                     iterations: int = 15, sample: int = 384) -> tuple[np.ndarray, np.ndarray]:
    """The prior's ``count`` best approximate self-symmetries (non-identity, mutually distinct).

    Rigid ICP of a farthest-point subset of the prior onto the whole prior from each of the 60
    group rotations, ranked by the symmetric mean nearest-neighbour residual: the poses a partial
    view can hardly tell from the right one. Returns rotations (S, 3, 3) and offsets (S, 3)
    such that ``E @ q + tau`` maps the prior approximately onto itself.
    """
    if count <= 0:
        return np.zeros((0, 3, 3)), np.zeros((0, 3))
    S = prior[farthest_point_sample(prior, sample, np.random.default_rng(0))]
    R = icosahedral_group().rotations.copy()
    t = np.zeros((len(R), 3))
    for _ in range(iterations):
        X = np.matmul(S, np.swapaxes(R, 1, 2)) + t[:, None]
        _, idx = tree.query(X.reshape(-1, 3), workers=workers)
        R, _, mu_s, mu_d = _umeyama(np.broadcast_to(S, X.shape), prior[idx.reshape(len(R), -1)],
                                    np.ones((len(R), len(S))))
        t = mu_d - np.einsum("hij,hj->hi", R, mu_s)
    X = np.matmul(S, np.swapaxes(R, 1, 2)) + t[:, None]
    forward, _ = tree.query(X.reshape(-1, 3), workers=workers)
    back, _ = cKDTree(S).query(X.reshape(len(R), -1, 3).transpose(1, 0, 2).reshape(-1, 3), workers=workers)
    back = np.zeros(len(R)) if len(back) == 0 else back.reshape(len(S), len(R)).mean(axis=0)
    residual = (forward.reshape(len(R), -1).mean(axis=1) + back) / 2
    # Distinct from the identity (index 0 below) and from each other.
    R_all = np.concatenate([np.eye(3)[None], R])
    t_all = np.concatenate([np.zeros((1, 3)), t])
    order = np.concatenate([[0], np.argsort(residual, kind="stable") + 1])
    keep = _distinct(order, R_all, t_all, np.ones(len(R_all)), count + 1, symmetric, offset=np.inf)
    keep = keep[keep != 0]
    return R_all[keep], t_all[keep]


class IcpEstimator(PerViewEstimator):
    """Multi-start, visibility-aware scaled ICP of the category prior (see the module docstring).

    Args:
        config: an ``IcpConfig``, a mapping for ``IcpConfig.from_dict`` or the path of a YAML file
            for ``load_icp_config``; keyword arguments override fields, e.g.
            ``IcpEstimator(num_start_rotations=30, iterations=10)``.
        seed: shortcut for ``config.seed``.
    """

    name = "icp"

    def __init__(self, config: IcpConfig | dict | None = None, seed: int | None = None, **overrides):
        if isinstance(config, (str, Path)):
            config = load_icp_config(config)
        elif not isinstance(config, IcpConfig):
            config = IcpConfig.from_dict(config)
        if seed is not None:
            overrides["seed"] = seed
        if overrides:
            config = IcpConfig.from_dict({**dataclasses.asdict(config), **overrides}, "IcpEstimator arguments")
        self.config = config
        self._starts = _start_rotations(config.num_start_rotations, config.yaw_offsets_deg)
        self._box = _box_expansions() if config.box_expansions else np.zeros((0, 3, 3))
        self._models: dict[tuple, _PriorModel] = {}

    # -- the estimator contract ----------------------------------------------------------------

    @property
    def seed(self) -> int:
        return self.config.seed

    def configuration(self) -> dict:
        """Every ``IcpConfig`` field (the seed included), as plain data."""
        return as_plain_dict(self.config)

    def estimate_view(self, view, priors, scene_index, view_index):
        """Per instance, with the view's depth image to tell occluded prior points from missing ones."""
        context = DepthContext(np.asarray(view.depth, dtype=np.float64), np.asarray(view.intrinsics, np.float64))
        return [
            self.estimate_instance(view.points[k], view.normals[k], str(view.categories[k]),
                                   int(view.instance_ids[k]), priors, depth_context=context,
                                   rng=self.instance_rng(scene_index, view_index, int(view.instance_ids[k])))
            for k in range(len(view.instance_ids))
        ]

    def estimate_instance(self, points, normals, category, instance_id, priors,
                          depth_context: DepthContext | None = None, *, rng: np.random.Generator) -> InstanceEstimate:
        """Register ``priors[category]`` to one (N0, 3) camera-frame partial cloud.

        ``normals`` (N0, 3) may be None (then estimated); ``depth_context`` is optional; ``rng``
        (required) is this instance's Generator (``estimate_view`` derives it from the seed, the
        scene, the view and the instance id).
        """
        if category not in priors:
            raise KeyError(f"no shape prior for category {category!r}; have {sorted(priors)}")
        model = self._model(category, priors[category])
        result = self.register(points, model, rng, depth_context, normals=normals,
                               symmetric=category in self.config.symmetric_categories)
        score = float(np.exp(-result.cost / (self.config.confidence_scale * result.scale)))
        return InstanceEstimate(
            instance_id=instance_id, category=category, rotation=result.rotation, translation=result.translation,
            scale=result.scale, size=model.size, shape=model.points, score=float(np.clip(score, 0.0, 1.0)),
        )

    # -- preparation ---------------------------------------------------------------------------

    def _model(self, category: str, prior: np.ndarray) -> _PriorModel:
        """The prepared prior, cached by category and content."""
        prior = np.asarray(prior, dtype=np.float64).reshape(-1, 3)
        key = (category, prior.shape, hashlib.sha1(prior.tobytes()).hexdigest())
        model = self._models.get(key)
        if model is None:
            cfg = self.config
            tree = cKDTree(prior)
            E, tau = _near_symmetries(prior, tree, cfg.num_self_symmetries, category in cfg.symmetric_categories,
                                      cfg.workers)
            size = prior.max(axis=0) - prior.min(axis=0)
            spacing = _median_spacing(tree, prior)
            normals = _prior_normals(prior, tree, spacing)
            sub_idx = farthest_point_sample(prior, cfg.coarse_prior_points, np.random.default_rng(0))
            sub = prior[sub_idx]
            sub_tree = cKDTree(sub)
            coarse = _PriorModel(sub, normals[sub_idx], sub_tree, size, _median_spacing(sub_tree, sub), E, tau)
            model = _PriorModel(prior, normals, tree, size, spacing, E, tau, coarse)
            self._models[key] = model
        return model

    @staticmethod
    def _cloud(P: np.ndarray, N: np.ndarray) -> _Cloud:
        tree = cKDTree(P)
        return _Cloud(P, N, tree, _median_spacing(tree, P))

    # -- geometry of hypotheses ------------------------------------------------------------------

    @staticmethod
    def _transform(model: _PriorModel, R, s, t) -> np.ndarray:
        """(H, N, 3) prior points in the camera frame under hypotheses (R, s, t)."""
        return s[:, None, None] * np.matmul(model.points, np.swapaxes(R, 1, 2)) + t[:, None, :]

    def _visible(self, X: np.ndarray, s: np.ndarray, model: _PriorModel, R: np.ndarray) -> np.ndarray:
        """(H, N) bool: prior points (H, N, 3, camera frame) not hidden by the prior itself.

        Back-face culling with the prior's outward normals (which alone settles thin parts), then
        a z-buffer over perspective-projected points with cells of ``visibility_cell`` point
        spacings at the object's depth: a point is visible within ``visibility_tolerance`` cells
        of its cell's nearest front-facing point.
        """
        H = len(X)
        spacing = model.spacing
        facing = (np.matmul(model.normals, np.swapaxes(R, 1, 2)) * X).sum(-1) < 0
        cell = self.config.visibility_cell * spacing * s  # (H,) metres
        z = np.maximum(X[..., 2], 1e-3)
        cs = (cell / np.median(z, axis=1))[:, None]  # in normalised image units
        u = X[..., 0] / z
        v = X[..., 1] / z
        iu = np.minimum(np.floor((u - u.min(axis=1, keepdims=True)) / cs).astype(np.int64), 255)
        iv = np.minimum(np.floor((v - v.min(axis=1, keepdims=True)) / cs).astype(np.int64), 255)
        gu, gv = int(iu.max()) + 1, int(iv.max()) + 1
        key = (np.arange(H)[:, None] * gv + iv) * gu + iu
        zmin = np.full(H * gu * gv, np.inf)
        np.minimum.at(zmin, key[facing], z[facing])
        return facing & (z <= zmin[key] + self.config.visibility_tolerance * cell[:, None])

    @staticmethod
    def _touches_border(P: np.ndarray, ctx: DepthContext, margin: float = 3.0) -> bool:
        """Whether the cloud reaches the image border (the object may continue out of view)."""
        h, w = ctx.depth.shape
        z = np.maximum(P[:, 2], 1e-3)
        u = P[:, 0] / z * ctx.K[0, 0] + ctx.K[0, 2]
        v = P[:, 1] / z * ctx.K[1, 1] + ctx.K[1, 2]
        return bool(u.min() < margin or v.min() < margin or u.max() > w - 1 - margin or v.max() > h - 1 - margin)

    def _occluded(self, X: np.ndarray, ctx: DepthContext | None) -> np.ndarray:
        """(H, N) bool: points that cannot be judged (outside the image, no return) or that lie
        behind a nearer observed surface."""
        if ctx is None:
            return np.zeros(X.shape[:2], dtype=bool)
        z = np.maximum(X[..., 2], 1e-3)
        h, w = ctx.depth.shape
        col = np.rint(X[..., 0] / z * ctx.K[0, 0] + ctx.K[0, 2]).astype(np.int64)
        row = np.rint(X[..., 1] / z * ctx.K[1, 1] + ctx.K[1, 2]).astype(np.int64)
        inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        d = ctx.depth[np.clip(row, 0, h - 1), np.clip(col, 0, w - 1)]
        return ~inside | (d <= 0) | (d < z - self.config.occlusion_margin)

    def _cloud_to_prior(self, cloud: _Cloud, model: _PriorModel, R, s, t, visible=None):
        """Nearest prior point of every cloud point under each hypothesis.

        With ``visible`` (H, N), the first *visible* prior point among the 4 nearest is taken
        (the cloud lies on the visible side), else the nearest.

        Returns (H, M) prior indices, surface distances (metres) and tangential excesses.
        """
        P = cloud.points
        H, M = len(s), len(P)
        Y = np.matmul(P[None] - t[:, None, :], R) / s[:, None, None]  # the cloud in the NOCS frame
        k = min(4, len(model.points)) if visible is not None else 1
        _, idx = model.tree.query(Y.reshape(-1, 3), k=k, workers=self.config.workers)
        idx = idx.reshape(H, M, k)
        if k > 1:
            ok = np.take_along_axis(visible, idx.reshape(H, -1), axis=1).reshape(H, M, k)
            first = np.where(ok.any(axis=2), ok.argmax(axis=2), 0)
            idx = np.take_along_axis(idx, first[..., None], 2)
        idx = idx[..., 0]
        # Offsets in metres, camera frame: s R (y - q) = p - (s R q + t).
        e = s[:, None, None] * np.matmul(Y - model.points[idx], np.swapaxes(R, 1, 2))
        d, excess = _surface_distance(e, cloud.normals[None], (model.spacing * s)[:, None])
        return idx, d, excess

    def _evaluate(self, cloud: _Cloud, model: _PriorModel, R, s, t, ctx):
        """Correspondences and partiality-aware cost of hypotheses (R, s, t).

        Returns a dict: cloud -> visible prior matches ``c2p_idx``, ``c2p_dist``, ``c2p_excess``
        (H, M); prior -> cloud matches ``p2c_idx``, ``p2c_dist``, ``p2c_excess`` (H, N) and
        ``charged`` (H, N), the prior points the camera would see (not hidden by the prior, not
        occluded in the depth image); and ``cost`` (H,) in metres.
        """
        cfg = self.config
        H = len(s)
        X = self._transform(model, R, s, t)
        vis = self._visible(X, s, model, R)
        c2p_idx, c2p_dist, c2p_excess = self._cloud_to_prior(cloud, model, R, s, t, vis)
        charged = vis & ~self._occluded(X, ctx)
        _, pidx = cloud.tree.query(X.reshape(-1, 3), k=1, workers=cfg.workers)
        pidx = pidx.reshape(H, -1)
        pd, p_excess = _surface_distance(X - cloud.points[pidx], cloud.normals[pidx], cloud.spacing)
        trunc = cfg.score_truncation * s[:, None]
        # Truncated means, not trimmed ones: a small distinctive part (a mug handle) must count.
        c2p_cost = np.minimum(c2p_dist, trunc).mean(axis=1)
        p2c_cost = (np.minimum(pd, trunc) * charged).sum(axis=1) / np.maximum(charged.sum(axis=1), 1)
        return dict(c2p_idx=c2p_idx, c2p_dist=c2p_dist, c2p_excess=c2p_excess, p2c_idx=pidx, p2c_dist=pd,
                    p2c_excess=p_excess, charged=charged, cost=c2p_cost + cfg.visibility_weight * p2c_cost)

    # -- ICP -------------------------------------------------------------------------------------

    def _step(self, model, src_idx, dst, normals, w, beyond, R, s, t, s_bounds):
        """One similarity update from pairs prior[src_idx] (H, K) -> dst (H, K, 3) with target
        normals (H, K, 3), weights w (H, K) and ``beyond`` (H, K): pairs whose tangential offset
        exceeds the spacing, which also get point-to-point residuals."""
        x = s[:, None, None] * np.matmul(model.points[src_idx], np.swapaxes(R, 1, 2)) + t[:, None, :]
        w_point = w * self.config.point_weight * np.where(beyond, 1.0, 0.05)
        dR, f, c, dt = _plane_step(x, dst, normals, w, w_point)
        s_new = np.clip(s * f, *s_bounds)
        t_new = (s_new / s)[:, None] * np.einsum("hij,hj->hi", dR, t - c) + c + dt
        return np.matmul(dR, R), s_new, t_new

    def _coarse_icp(self, cloud: _Cloud, model: _PriorModel, R, s, t, iterations, s_bounds):
        """Cloud -> prior trimmed ICP: one nearest-neighbour query per cloud point and hypothesis."""
        H = len(s)
        dst = np.broadcast_to(cloud.points, (H,) + cloud.points.shape)
        nrm = np.broadcast_to(cloud.normals, dst.shape)
        for _ in range(iterations):
            idx, dist, excess = self._cloud_to_prior(cloud, model, R, s, t)
            w = _trim_weights(dist, np.ones_like(dist, bool), self.config.trim_fraction)
            R_new, s_new, t_new = self._step(model, idx, dst, nrm, w, excess > 0, R, s, t, s_bounds)
            done = _converged(R, s, t, R_new, s_new, t_new)
            R, s, t = R_new, s_new, t_new
            if done:
                break
        return R, s, t

    def _fine_icp(self, cloud: _Cloud, model: _PriorModel, R, s, t, iterations, s_bounds, ctx):
        """Both directions: cloud -> visible prior, and charged visible prior -> cloud."""
        cfg = self.config
        H, M, N = len(s), len(cloud.points), len(model.points)
        all_prior = np.broadcast_to(np.arange(N), (H, N))
        dst_c = np.broadcast_to(cloud.points, (H, M, 3))
        nrm_c = np.broadcast_to(cloud.normals, (H, M, 3))
        for _ in range(iterations):
            ev = self._evaluate(cloud, model, R, s, t, ctx)
            w_c = _trim_weights(ev["c2p_dist"], np.ones((H, M), bool), cfg.trim_fraction)
            w_c = w_c / np.maximum(w_c.sum(axis=1, keepdims=True), 1)
            if cfg.visibility_weight > 0:
                valid = ev["charged"] & (ev["p2c_dist"] < cfg.truncation * s[:, None])
                w_p = _trim_weights(ev["p2c_dist"], valid, cfg.trim_fraction)
                w_p = cfg.visibility_weight * w_p / np.maximum(w_p.sum(axis=1, keepdims=True), 1)
                src = np.concatenate([ev["c2p_idx"], all_prior], 1)
                dst = np.concatenate([dst_c, cloud.points[ev["p2c_idx"]]], 1)
                nrm = np.concatenate([nrm_c, cloud.normals[ev["p2c_idx"]]], 1)
                w = np.concatenate([w_c, w_p], 1)
                beyond = np.concatenate([ev["c2p_excess"] > 0, ev["p2c_excess"] > 0], 1)
            else:
                src, dst, nrm, w, beyond = ev["c2p_idx"], dst_c, nrm_c, w_c, ev["c2p_excess"] > 0
            R_new, s_new, t_new = self._step(model, src, dst, nrm, w, beyond, R, s, t, s_bounds)
            done = _converged(R, s, t, R_new, s_new, t_new)
            R, s, t = R_new, s_new, t_new
            if done:
                break
        return R, s, t

    def register(self, points: np.ndarray, model: _PriorModel, rng: np.random.Generator,
                 ctx: DepthContext | None = None, normals: np.ndarray | None = None,
                 symmetric: bool = False) -> IcpResult:
        """Best similarity (R, t, s) of a prepared prior to a (N0, 3) camera-frame cloud.

        ``rng`` picks the start of the farthest-point subsampling (the only random choice).
        ``normals`` (N0, 3): the cloud's unit normals (missing or invalid ones are estimated).
        ``symmetric``: hypotheses differing by a turn about the NOCS y axis are duplicates.
        """
        cfg = self.config
        P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        N = None if normals is None else np.asarray(normals, dtype=np.float64).reshape(P.shape)
        keep = distinct_point_indices(P)  # drawn with replacement: each repeated point once
        P = P[keep]
        if len(P) < 3:
            raise ValueError(f"a partial cloud needs at least 3 distinct finite points, got {len(P)}")
        N = _cloud_normals(P, None if N is None else N[keep])
        if cfg.denoise_neighbours:
            P = _denoise_along_rays(P, N, cfg.denoise_neighbours)
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"register: rng must be a numpy Generator, got {type(rng).__name__}")
        extent = _robust_extent(P)
        upper = cfg.scale_bounds[1]
        if ctx is not None and self._touches_border(P, ctx):
            upper = max(upper, cfg.truncated_scale_bound)
        s_bounds = (cfg.scale_bounds[0] * extent, upper * extent)
        centroid = P.mean(axis=0)
        full = self._cloud(P, N)
        sub = farthest_point_sample(P, cfg.coarse_points, rng)
        coarse = self._cloud(P[sub], N[sub])

        # Starts: the visible side of each rotated prior centred on the cloud centroid.
        R = self._starts.copy()
        H = len(R)
        s = np.full(H, float(np.clip(cfg.init_scale_ratio * extent, *s_bounds)))
        t = np.broadcast_to(centroid, (H, 3)).copy()
        X = self._transform(model.coarse, R, s, t)
        vis = self._visible(X, s, model.coarse, R)
        t += centroid - (X * vis[..., None]).sum(axis=1) / np.maximum(vis.sum(axis=1), 1)[:, None]

        R, s, t = self._coarse_icp(coarse, model.coarse, R, s, t, cfg.coarse_iterations, s_bounds)
        cost = self._evaluate(coarse, model.coarse, R, s, t, ctx)["cost"]

        E = np.concatenate([model.symmetries, self._box])
        if cfg.expand_best > 0 and len(E):
            tau = np.concatenate([model.symmetry_offsets, np.zeros((len(self._box), 3))])
            seeds = _distinct(np.argsort(cost, kind="stable"), R, t, s, cfg.expand_best, symmetric)
            # p = s R (E q + tau) + t: rotation R E, translation t + s R tau.
            Rx = np.matmul(R[seeds][:, None], E[None]).reshape(-1, 3, 3)
            sx = np.repeat(s[seeds], len(E))
            tx = (t[seeds][:, None] + s[seeds][:, None, None] * np.einsum("hij,ej->hei", R[seeds], tau)).reshape(-1, 3)
            Rx, sx, tx = self._coarse_icp(coarse, model.coarse, Rx, sx, tx, cfg.expand_iterations, s_bounds)
            cx = self._evaluate(coarse, model.coarse, Rx, sx, tx, ctx)["cost"]
            R, s, t = np.concatenate([R, Rx]), np.concatenate([s, sx]), np.concatenate([t, tx])
            cost = np.concatenate([cost, cx])

        best = _distinct(np.argsort(cost, kind="stable"), R, t, s, cfg.top_k, symmetric)
        R, s, t = R[best], s[best], t[best]
        # Successive halving: a third of the iterations for all, the rest for the better half.
        warmup = cfg.iterations // 3 if len(best) > 2 else 0
        if warmup:
            R, s, t = self._fine_icp(full, model, R, s, t, warmup, s_bounds, ctx)
            cost = self._evaluate(full, model, R, s, t, ctx)["cost"]
            keep = np.argsort(cost, kind="stable")[: (len(best) + 1) // 2]
            R, s, t = R[keep], s[keep], t[keep]
        R, s, t = self._fine_icp(full, model, R, s, t, cfg.iterations - warmup, s_bounds, ctx)
        cost = self._evaluate(full, model, R, s, t, ctx)["cost"]
        i = int(np.argmin(cost))
        return IcpResult(rotation=R[i], translation=t[i], scale=float(s[i]), cost=float(cost[i]), costs=cost)
