"""Classical baseline: multi-start, visibility-aware scaled ICP of the category prior.

What a user would pick instead of a network: register the category shape prior (NOCS frame)
to an instance's partial cloud (camera frame) with a similarity transform
``p_cam = s * R @ p_nocs + t`` and report the prior's box and points as size and shape (the
baseline does not deform the shape). It reads only the observation and the priors.

Method (hypotheses batched as (H, N, 3) numpy arrays; one cKDTree per prior, built once). This
module holds the configuration and the stages; the pieces live in ``selfsrpe.registration``:
``preprocess`` (step 1), ``hypotheses`` (starts, look-alikes, distinct hypotheses), ``solver``
(the similarity steps) and ``visibility`` (prior normals, z-buffer, occlusion):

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
   Optionally (``upright_weight`` > 0, and only where the view's up axis is known) hypotheses are
   *ranked* by that cost plus the pose score's upright term (``selfsrpe.model.pose_score``):
   ``upright_weight * (1 - y . up)`` in confidence units, y = R e_y the NOCS up axis and ``up``
   the world's z axis, both in the camera frame, ``up`` read from the view's ``camera_to_world``
   (a sensor extrinsic, not ground truth). It ranks only (expansion seeds, the fine stage's
   ``top_k``, the successive halving, the final pick): it is no residual of the ICP steps, and the
   score is computed from the cost without it.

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
from selfsrpe.registration.hypotheses import box_expansions, distinct_hypotheses, near_symmetries, start_rotations
from selfsrpe.registration.preprocess import cloud_normals, denoise_along_rays, median_spacing, robust_extent
from selfsrpe.registration.ray_alignment import along_ray_offset, shift_along_ray
from selfsrpe.registration.observed_box import fit_boxes_to_view
from selfsrpe.registration.solver import converged, plane_step, surface_distance, trim_weights
from selfsrpe.registration.visibility import (DepthContext, occluded_points, prior_normals, touches_border,
                                              visible_points)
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
        upright_weight: weight of the upright term ``upright_weight * (1 - y . up)`` added to the
            cost that ranks hypotheses (never to the ICP steps, never to the score), with y = R e_y
            the hypothesis' NOCS up axis and ``up`` the world's z axis, both in the camera frame
            (``up`` from the view's ``camera_to_world``; ``estimate_view`` only, off without it).
            Unit: the confidence unit ``confidence_scale * s`` (metres, s the hypothesis' scale;
            one unit of cost is a factor 1/e of the score), so the term is what a hypothesis'
            would-be score ``exp(-cost / (confidence_scale * s))`` would lose by a factor
            ``exp(-upright_weight * (1 - y . up))``. At 0.5 the upside-down flip costs 1 unit, a
            90 degree tilt 0.5 and a 15 degree tilt 0.017, while good fits cost about 0.15-0.25
            units (scores 0.8-0.85): a strong preference that still lets clear geometry tilt or
            lay an object down. 0 (the default) = off: exactly the estimates without the term.
            Accepted >= 0.
        symmetric_categories: categories whose hypotheses that differ only by a turn about the
            NOCS y axis are duplicates (when choosing distinct hypotheses); by default
            ``simgen.Y_SYMMETRIC_CATEGORIES``, the one list of them.
        ray_alignment: after the pick, move the translation along the camera ray through it so
            that the raw cloud's depth noise straddles the posed prior's facing surface
            (``selfsrpe.registration.ray_alignment``; the median residual along the rays). Off
            by default: exactly the estimates without it.
        table_contact: last, stretch an upright estimate's posed prior along its vertical NOCS
            axis so that its top stays and its bottom touches the table, z = 0 of the view's
            ``camera_to_world`` (``selfsrpe.registration.table_contact``; ``estimate_view`` only).
            Off by default.
        silhouette_width: categories (symmetric about NOCS y) whose upright estimates get their
            horizontal NOCS axes rescaled to the observed outline's width across the view, after
            the table contact (``selfsrpe.registration.silhouette_width``; ``estimate_view`` only).
            Empty by default.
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
    upright_weight: float = 0.0
    symmetric_categories: tuple[str, ...] = tuple(sorted(Y_SYMMETRIC_CATEGORIES))
    ray_alignment: bool = False
    table_contact: bool = False
    silhouette_width: tuple[str, ...] = ()
    seed: int = 0
    workers: int = 2

    def __post_init__(self) -> None:
        # Direct construction may pass lists; YAML goes through the typed loader (``from_dict``).
        object.__setattr__(self, "yaw_offsets_deg", tuple(float(a) for a in self.yaw_offsets_deg))
        object.__setattr__(self, "scale_bounds", tuple(float(b) for b in self.scale_bounds))
        object.__setattr__(self, "symmetric_categories", tuple(str(c) for c in self.symmetric_categories))
        object.__setattr__(self, "silhouette_width", tuple(str(c) for c in self.silhouette_width))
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
        wrong = sorted(set(self.silhouette_width) - Y_SYMMETRIC_CATEGORIES)
        if wrong:
            raise ConfigError(f"silhouette_width: {wrong} not symmetric about y; "
                              f"accepted: {sorted(Y_SYMMETRIC_CATEGORIES)}")
        for key in ("coarse_points", "coarse_prior_points", "top_k"):
            if getattr(self, key) < 1:
                raise ConfigError(f"{key} = {getattr(self, key)}: accepted >= 1")
        for key in ("coarse_iterations", "expand_iterations", "iterations", "expand_best", "num_self_symmetries",
                    "denoise_neighbours", "point_weight", "visibility_weight", "upright_weight", "seed"):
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


def up_in_camera(camera_to_world) -> np.ndarray | None:
    """(4, 4) camera -> world extrinsics (world z up) -> (3,) unit world up axis in the camera
    frame (the numpy twin of ``selfsrpe.model.pose_score.up_in_camera``), or None when unknown
    (missing, not finite, or a degenerate rotation)."""
    if camera_to_world is None:
        return None
    M = np.asarray(camera_to_world, dtype=np.float64)
    if M.shape != (4, 4) or not np.isfinite(M).all():
        return None
    up = M[2, :3]
    norm = float(np.linalg.norm(up))
    return up / norm if norm > 1e-9 else None


@dataclasses.dataclass
class IcpResult:
    """The selected hypothesis, and the costs (metres) of all finally refined ones.

    ``cost``/``costs`` are the partiality-aware cost without the upright term (the score is
    computed from it); ``selection_costs`` what ranked the final hypotheses (the costs plus the
    upright term in metres; the costs themselves when the term is off).
    """

    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    cost: float
    costs: np.ndarray
    selection_costs: np.ndarray | None = None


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
        self._starts = start_rotations(config.num_start_rotations, config.yaw_offsets_deg)
        self._box = box_expansions() if config.box_expansions else np.zeros((0, 3, 3))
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
        up = up_in_camera(getattr(view, "camera_to_world", None)) if self.config.upright_weight > 0 else None
        estimates = [
            self.estimate_instance(view.points[k], view.normals[k], str(view.categories[k]),
                                   int(view.instance_ids[k]), priors, depth_context=context,
                                   rng=self.instance_rng(scene_index, view_index, int(view.instance_ids[k])), up=up)
            for k in range(len(view.instance_ids))
        ]
        return fit_boxes_to_view(estimates, view, self.config.table_contact, self.config.silhouette_width)

    def estimate_instance(self, points, normals, category, instance_id, priors,
                          depth_context: DepthContext | None = None, *, rng: np.random.Generator,
                          up: np.ndarray | None = None) -> InstanceEstimate:
        """Register ``priors[category]`` to one (N0, 3) camera-frame partial cloud.

        ``normals`` (N0, 3) may be None (then estimated); ``depth_context`` is optional; ``rng``
        (required) is this instance's Generator (``estimate_view`` derives it from the seed, the
        scene, the view and the instance id). ``up`` (3,): the world's up axis in the camera frame
        (``estimate_view`` reads it from the view's ``camera_to_world``), used by the upright term
        only (``upright_weight``); None = unknown, no upright term.
        """
        if category not in priors:
            raise KeyError(f"no shape prior for category {category!r}; have {sorted(priors)}")
        model = self._model(category, priors[category])
        result = self.register(points, model, rng, depth_context, normals=normals,
                               symmetric=category in self.config.symmetric_categories, up=up)
        # The score from the cost without the upright term: confidences stay comparable with it off.
        score = float(np.exp(-result.cost / (self.config.confidence_scale * result.scale)))
        return InstanceEstimate(
            instance_id=instance_id, category=category, rotation=result.rotation, translation=result.translation,
            scale=result.scale, size=model.size, shape=model.points, score=float(np.clip(score, 0.0, 1.0)),
        )

    # -- preparation ---------------------------------------------------------------------------

    def _model(self, category: str, prior: np.ndarray, cache: bool = True, symmetries: bool = True) -> _PriorModel:
        """The prepared prior, cached by category, content and ``symmetries`` (``cache`` False:
        prepared anew and not kept). ``symmetries`` False skips the self-symmetry search, which
        only the expansion step of ``register`` uses."""
        prior = np.asarray(prior, dtype=np.float64).reshape(-1, 3)
        key = (category, prior.shape, hashlib.sha1(prior.tobytes()).hexdigest(), symmetries)
        model = self._models.get(key)
        if model is None:
            cfg = self.config
            tree = cKDTree(prior)
            if symmetries:
                E, tau = near_symmetries(prior, tree, cfg.num_self_symmetries, category in cfg.symmetric_categories,
                                          cfg.workers)
            else:
                E, tau = np.zeros((0, 3, 3)), np.zeros((0, 3))
            size = prior.max(axis=0) - prior.min(axis=0)
            spacing = median_spacing(tree, prior)
            normals = prior_normals(prior, tree, spacing)
            sub_idx = farthest_point_sample(prior, cfg.coarse_prior_points, np.random.default_rng(0))
            sub = prior[sub_idx]
            sub_tree = cKDTree(sub)
            coarse = _PriorModel(sub, normals[sub_idx], sub_tree, size, median_spacing(sub_tree, sub), E, tau)
            model = _PriorModel(prior, normals, tree, size, spacing, E, tau, coarse)
            if cache:
                self._models[key] = model
        return model

    @staticmethod
    def _cloud(P: np.ndarray, N: np.ndarray) -> _Cloud:
        tree = cKDTree(P)
        return _Cloud(P, N, tree, median_spacing(tree, P))

    # -- geometry of hypotheses ------------------------------------------------------------------

    @staticmethod
    def _transform(model: _PriorModel, R, s, t) -> np.ndarray:
        """(H, N, 3) prior points in the camera frame under hypotheses (R, s, t)."""
        return s[:, None, None] * np.matmul(model.points, np.swapaxes(R, 1, 2)) + t[:, None, :]

    def _visible(self, X: np.ndarray, s: np.ndarray, model: _PriorModel, R: np.ndarray) -> np.ndarray:
        """(H, N) bool: prior points X (H, N, 3) not hidden by the prior itself (``visible_points``)."""
        return visible_points(X, R, s, model.normals, model.spacing, self.config.visibility_cell,
                              self.config.visibility_tolerance)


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
        d, excess = surface_distance(e, cloud.normals[None], (model.spacing * s)[:, None])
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
        charged = vis & ~occluded_points(X, ctx, cfg.occlusion_margin)
        _, pidx = cloud.tree.query(X.reshape(-1, 3), k=1, workers=cfg.workers)
        pidx = pidx.reshape(H, -1)
        pd, p_excess = surface_distance(X - cloud.points[pidx], cloud.normals[pidx], cloud.spacing)
        trunc = cfg.score_truncation * s[:, None]
        # Truncated means, not trimmed ones: a small distinctive part (a mug handle) must count.
        c2p_cost = np.minimum(c2p_dist, trunc).mean(axis=1)
        p2c_cost = (np.minimum(pd, trunc) * charged).sum(axis=1) / np.maximum(charged.sum(axis=1), 1)
        return dict(c2p_idx=c2p_idx, c2p_dist=c2p_dist, c2p_excess=c2p_excess, p2c_idx=pidx, p2c_dist=pd,
                    p2c_excess=p_excess, charged=charged, cost=c2p_cost + cfg.visibility_weight * p2c_cost)

    def _ranking(self, cost: np.ndarray, R: np.ndarray, s: np.ndarray, up: np.ndarray | None) -> np.ndarray:
        """(H,) the cost that ranks hypotheses: ``cost`` (metres) plus the upright term
        ``upright_weight * confidence_scale * s * (1 - y . up)`` with y = R e_y; ``cost`` itself
        (the same array) when the term is off or ``up`` is unknown."""
        w = self.config.upright_weight
        if w <= 0 or up is None:
            return cost
        alignment = R[:, :, 1] @ up
        return cost + w * self.config.confidence_scale * s * (1.0 - alignment)

    # -- ICP -------------------------------------------------------------------------------------

    def _step(self, model, src_idx, dst, normals, w, beyond, R, s, t, s_bounds, lock_rotation=False):
        """One similarity update from pairs prior[src_idx] (H, K) -> dst (H, K, 3) with target
        normals (H, K, 3), weights w (H, K) and ``beyond`` (H, K): pairs whose tangential offset
        exceeds the spacing, which also get point-to-point residuals."""
        x = s[:, None, None] * np.matmul(model.points[src_idx], np.swapaxes(R, 1, 2)) + t[:, None, :]
        w_point = w * self.config.point_weight * np.where(beyond, 1.0, 0.05)
        dR, f, c, dt = plane_step(x, dst, normals, w, w_point, lock_rotation=lock_rotation)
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
            w = trim_weights(dist, np.ones_like(dist, bool), self.config.trim_fraction)
            R_new, s_new, t_new = self._step(model, idx, dst, nrm, w, excess > 0, R, s, t, s_bounds)
            done = converged(R, s, t, R_new, s_new, t_new)
            R, s, t = R_new, s_new, t_new
            if done:
                break
        return R, s, t

    def _fine_icp(self, cloud: _Cloud, model: _PriorModel, R, s, t, iterations, s_bounds, ctx, lock_rotation=False):
        """Both directions: cloud -> visible prior, and charged visible prior -> cloud."""
        cfg = self.config
        H, M, N = len(s), len(cloud.points), len(model.points)
        all_prior = np.broadcast_to(np.arange(N), (H, N))
        dst_c = np.broadcast_to(cloud.points, (H, M, 3))
        nrm_c = np.broadcast_to(cloud.normals, (H, M, 3))
        for _ in range(iterations):
            ev = self._evaluate(cloud, model, R, s, t, ctx)
            w_c = trim_weights(ev["c2p_dist"], np.ones((H, M), bool), cfg.trim_fraction)
            w_c = w_c / np.maximum(w_c.sum(axis=1, keepdims=True), 1)
            if cfg.visibility_weight > 0:
                valid = ev["charged"] & (ev["p2c_dist"] < cfg.truncation * s[:, None])
                w_p = trim_weights(ev["p2c_dist"], valid, cfg.trim_fraction)
                w_p = cfg.visibility_weight * w_p / np.maximum(w_p.sum(axis=1, keepdims=True), 1)
                src = np.concatenate([ev["c2p_idx"], all_prior], 1)
                dst = np.concatenate([dst_c, cloud.points[ev["p2c_idx"]]], 1)
                nrm = np.concatenate([nrm_c, cloud.normals[ev["p2c_idx"]]], 1)
                w = np.concatenate([w_c, w_p], 1)
                beyond = np.concatenate([ev["c2p_excess"] > 0, ev["p2c_excess"] > 0], 1)
            else:
                src, dst, nrm, w, beyond = ev["c2p_idx"], dst_c, nrm_c, w_c, ev["c2p_excess"] > 0
            R_new, s_new, t_new = self._step(model, src, dst, nrm, w, beyond, R, s, t, s_bounds, lock_rotation)
            done = converged(R, s, t, R_new, s_new, t_new)
            R, s, t = R_new, s_new, t_new
            if done:
                break
        return R, s, t

    def _prepare_cloud(self, points, normals, ctx):
        """Step 1 on a (N0, 3) cloud: distinct points, normals, denoising along rays; returns the
        points (M, 3), their normals, the robust extent (metres) and the scale bounds (metres)."""
        cfg = self.config
        P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        N = None if normals is None else np.asarray(normals, dtype=np.float64).reshape(P.shape)
        keep = distinct_point_indices(P)  # drawn with replacement: each repeated point once
        P = P[keep]
        if len(P) < 3:
            raise ValueError(f"a partial cloud needs at least 3 distinct finite points, got {len(P)}")
        N = cloud_normals(P, None if N is None else N[keep])
        if cfg.denoise_neighbours:
            P = denoise_along_rays(P, N, cfg.denoise_neighbours)
        extent = robust_extent(P)
        upper = cfg.scale_bounds[1]
        if ctx is not None and touches_border(P, ctx):
            upper = max(upper, cfg.truncated_scale_bound)
        return P, N, extent, (cfg.scale_bounds[0] * extent, upper * extent)

    def polish(self, points: np.ndarray, normals: np.ndarray | None, category: str, priors: dict[str, np.ndarray],
               rotations: np.ndarray, translations: np.ndarray, scales: np.ndarray,
               depth_context: DepthContext | None = None, iterations: int | None = None,
               lock_rotation: bool = False, cache: bool = True, ray_alignment: bool | None = None) -> IcpResult:
        """Fine ICP (step 5, both directions) of ``priors[category]`` from given hypotheses, and the
        pick by the cost of step 6 (no upright term: the hypotheses' rotations are kept close).

        For another estimator's output: ``rotations`` (H, 3, 3), ``translations`` (H, 3) metres and
        ``scales`` (H,) metres, camera frame, ``p_cam = s R p_nocs + t``. ``iterations``: default
        ``config.iterations``. ``lock_rotation``: refine scale and translation only. ``cache``:
        keep the prepared shape for later calls (False for one-off shapes such as a reconstruction).
        ``ray_alignment``: align the picked pose along the ray (default ``config.ray_alignment``);
        ``iterations`` 0 with it aligns the given pose only. Deterministic (no random choice).
        """
        if category not in priors:
            raise KeyError(f"no shape prior for category {category!r}; have {sorted(priors)}")
        model = self._model(category, priors[category], cache=cache, symmetries=False)
        P, N, _, s_bounds = self._prepare_cloud(points, normals, depth_context)
        full = self._cloud(P, N)
        R = np.asarray(rotations, np.float64).reshape(-1, 3, 3)
        t = np.asarray(translations, np.float64).reshape(-1, 3)
        s = np.clip(np.asarray(scales, np.float64).reshape(-1), *s_bounds)
        R, s, t = self._fine_icp(full, model, R, s, t, self.config.iterations if iterations is None else iterations,
                                 s_bounds, depth_context, lock_rotation)
        cost = self._evaluate(full, model, R, s, t, depth_context)["cost"]
        i = int(np.argmin(cost))
        align = self.config.ray_alignment if ray_alignment is None else ray_alignment
        translation = self._align_along_ray(points, model, R[i], s[i], t[i]) if align else t[i]
        return IcpResult(rotation=R[i], translation=translation, scale=float(s[i]), cost=float(cost[i]), costs=cost,
                         selection_costs=cost)

    @staticmethod
    def _align_along_ray(points: np.ndarray, model: _PriorModel, R: np.ndarray, s: float, t: np.ndarray) -> np.ndarray:
        """(3,) ``t`` moved along its camera ray by ``along_ray_offset`` of the raw cloud (distinct
        points, not denoised: the denoising is not centred either) against the posed prior; ``t``
        itself when the offset is undefined (too few facing points)."""
        P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        P = P[distinct_point_indices(P)]
        offset = along_ray_offset(P, s * model.points @ R.T + t, model.normals @ R.T)
        return t if offset is None else shift_along_ray(t, offset)

    def register(self, points: np.ndarray, model: _PriorModel, rng: np.random.Generator,
                 ctx: DepthContext | None = None, normals: np.ndarray | None = None,
                 symmetric: bool = False, up: np.ndarray | None = None) -> IcpResult:
        """Best similarity (R, t, s) of a prepared prior to a (N0, 3) camera-frame cloud.

        ``rng`` picks the start of the farthest-point subsampling (the only random choice).
        ``normals`` (N0, 3): the cloud's unit normals (missing or invalid ones are estimated).
        ``symmetric``: hypotheses differing by a turn about the NOCS y axis are duplicates.
        ``up`` (3,): the world's up axis in the camera frame; with ``upright_weight`` > 0 every
        choice among hypotheses ranks by the cost plus the upright term (``_ranking``).
        """
        cfg = self.config
        if up is not None:
            up = np.asarray(up, dtype=np.float64).reshape(3)
            up = up / np.linalg.norm(up)
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"register: rng must be a numpy Generator, got {type(rng).__name__}")
        P, N, extent, s_bounds = self._prepare_cloud(points, normals, ctx)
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
            seeds = distinct_hypotheses(np.argsort(self._ranking(cost, R, s, up), kind="stable"), R, t, s,
                                        cfg.expand_best, symmetric)
            # p = s R (E q + tau) + t: rotation R E, translation t + s R tau.
            Rx = np.matmul(R[seeds][:, None], E[None]).reshape(-1, 3, 3)
            sx = np.repeat(s[seeds], len(E))
            tx = (t[seeds][:, None] + s[seeds][:, None, None] * np.einsum("hij,ej->hei", R[seeds], tau)).reshape(-1, 3)
            Rx, sx, tx = self._coarse_icp(coarse, model.coarse, Rx, sx, tx, cfg.expand_iterations, s_bounds)
            cx = self._evaluate(coarse, model.coarse, Rx, sx, tx, ctx)["cost"]
            R, s, t = np.concatenate([R, Rx]), np.concatenate([s, sx]), np.concatenate([t, tx])
            cost = np.concatenate([cost, cx])

        best = distinct_hypotheses(np.argsort(self._ranking(cost, R, s, up), kind="stable"), R, t, s, cfg.top_k,
                                   symmetric)
        R, s, t = R[best], s[best], t[best]
        # Successive halving: a third of the iterations for all, the rest for the better half.
        warmup = cfg.iterations // 3 if len(best) > 2 else 0
        if warmup:
            R, s, t = self._fine_icp(full, model, R, s, t, warmup, s_bounds, ctx)
            cost = self._evaluate(full, model, R, s, t, ctx)["cost"]
            keep = np.argsort(self._ranking(cost, R, s, up), kind="stable")[: (len(best) + 1) // 2]
            R, s, t = R[keep], s[keep], t[keep]
        R, s, t = self._fine_icp(full, model, R, s, t, cfg.iterations - warmup, s_bounds, ctx)
        cost = self._evaluate(full, model, R, s, t, ctx)["cost"]
        ranking = self._ranking(cost, R, s, up)
        i = int(np.argmin(ranking))
        translation = self._align_along_ray(points, model, R[i], s[i], t[i]) if cfg.ray_alignment else t[i]
        return IcpResult(rotation=R[i], translation=translation, scale=float(s[i]), cost=float(cost[i]), costs=cost,
                         selection_costs=ranking)
