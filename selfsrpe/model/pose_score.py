"""The pose score: how well a posed canonical shape explains an observed partial cloud.

One function serves training (the winner-take-all pose objective, ``selfsrpe.training``) and
inference (hypothesis selection in ``SelfSRPE.estimate``), so what selection prefers is what
training optimised. It departs from the paper's Eq. 13-14 (plain bidirectional Chamfer against the
whole posed shape) in three documented ways (docs/training.md):

1. **Visible surface.** Only the part of the posed shape that the camera would see is compared
   with the observation (a point z-buffer per hypothesis, ``visible_mask``). Plain Chamfer charges
   a correct pose for the shape's far side, which the partial view never shows, and so rates the
   upside-down flip of a bottle or a mug about as well as the truth.
2. **Means of truncated squared distances, in units of the cloud's RMS radius.** Eq. 13 sums
   squared distances; the visible part's size differs per hypothesis, so sums would favour
   hypotheses that show fewer points. Truncation (``truncation``) keeps mask noise and stray
   points from dominating; the unit (a property of the observation, the same for every hypothesis)
   only balances instances in a training batch and never changes a ranking.
3. **An upright term** (optional, ``upright_weight``): ``w * (1 - y . up)`` with y = R e_y the
   NOCS up axis in the camera frame and ``up`` the world's up axis in the camera frame, read from
   the view's ``camera_to_world`` (a sensor extrinsic, not ground truth). Objects standing on a
   table have y = up; the flip has y = -up. Off for recipes that pile objects at random.

Frames: camera frame (OpenCV: x right, y down, z forward), metres. A point ``x`` of the canonical
(NOCS) shape is posed as ``s R x + t``.
"""

from __future__ import annotations

import dataclasses

import torch

from simgen.config import ConfigError

SCORE_KINDS = ("chamfer", "visible")


@dataclasses.dataclass(frozen=True)
class ScoreConfig:
    """Which score selects (and, in training, trains) the pose/size hypotheses.

    kind: "chamfer" is the paper's Eq. 13 (bidirectional squared Chamfer, sums, whole shape);
    "visible" the score of this module. truncation: distances are capped at this many RMS radii of
    the observed cloud. grid_cells: z-buffer cells across the shape's bounding-box diagonal.
    depth_tolerance: a point within this fraction of the scale behind the front-most point of its
    cell still counts as visible. upright_weight: weight of the upright term (0 = off).
    shape_weight: weight of the visible-shape -> observation term against the observation ->
    visible-shape term (1 = the two means summed, as trained so far). Below 1 it charges less for
    shape that sticks out where nothing was observed: with the category prior as the shape, the
    prior's proportions differ from the instance's, and at full weight the free (R, t, s) optimum
    shrinks the prior to about 0.9 of the true scale (docs/training.md, "Scale bias").
    """

    kind: str = "chamfer"
    truncation: float = 0.5
    grid_cells: int = 14
    depth_tolerance: float = 0.06
    upright_weight: float = 0.0
    shape_weight: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in SCORE_KINDS:
            raise ConfigError(f"score.kind: unknown {self.kind!r}; accepted: {', '.join(SCORE_KINDS)}")
        if self.truncation <= 0 or self.grid_cells < 2 or self.depth_tolerance < 0 or self.upright_weight < 0:
            raise ConfigError(f"score: need truncation > 0, grid_cells >= 2, depth_tolerance >= 0 and "
                              f"upright_weight >= 0, got {self}")
        if not self.shape_weight > 0:
            raise ConfigError(f"score.shape_weight: need shape_weight > 0, got {self.shape_weight}")


def up_in_camera(camera_to_world: torch.Tensor) -> torch.Tensor:
    """(..., 4, 4) camera -> world extrinsics (world z up) -> (..., 3) unit up axis in the camera frame."""
    return camera_to_world[..., 2, :3] / camera_to_world[..., 2, :3].norm(dim=-1, keepdim=True).clamp_min(1e-9)


@torch.no_grad()
def visible_mask(posed: torch.Tensor, scales: torch.Tensor, grid_cells: int = 14,
                 depth_tolerance: float = 0.06) -> torch.Tensor:
    """Which points of each posed shape face the camera at the origin: a point z-buffer.

    Args:
        posed: (K, H, M, 3) posed shapes, camera frame, metres (z > 0 in front of the camera).
        scales: (K, H) their scales (bounding-box diagonals), metres.
    Returns:
        (K, H, M) bool. Points are binned by their image-plane direction (x/z, y/z) into square
        cells of ``1 / grid_cells`` of the shape's angular diagonal around its centre; a point is
        visible when its depth is within ``depth_tolerance * s`` of its cell's nearest point.
        Points behind the camera are never visible. Piecewise constant in the pose: no gradient.
    """
    k, h, m, _ = posed.shape
    z = posed[..., 2].clamp_min(1e-6)
    u, v = posed[..., 0] / z, posed[..., 1] / z
    centre_z = posed[..., 2].mean(-1).clamp_min(1e-3)  # (K, H)
    cell = (scales / (grid_cells * centre_z)).clamp_min(1e-9)[..., None]  # angular cell size
    half = grid_cells  # the shape spans about grid_cells cells; 2 * half + 1 per axis leaves margin
    iu = ((u - u.mean(-1, keepdim=True)) / cell).floor().clamp(-half, half).long() + half
    iv = ((v - v.mean(-1, keepdim=True)) / cell).floor().clamp(-half, half).long() + half
    side = 2 * half + 1
    key = (torch.arange(k * h, device=posed.device).reshape(k, h, 1) * side + iu) * side + iv
    nearest = torch.full((k * h * side * side,), float("inf"), dtype=posed.dtype, device=posed.device)
    nearest = nearest.scatter_reduce(0, key.flatten(), posed[..., 2].flatten(), reduce="amin")
    front = nearest[key] + depth_tolerance * scales[..., None]
    return (posed[..., 2] <= front) & (posed[..., 2] > 0)


def _squared_distances(shape: torch.Tensor, observed: torch.Tensor) -> torch.Tensor:
    """(K, h, M, N) squared distances between (K, h, M, 3) and (K, N, 3) points, one axis at a time.

    The same float32 values, bit for bit, as summing the broadcast (K, h, M, N, 3) squared
    differences, at 1.5-3x its speed on the CPU (no 5-D temporary, no reduction over a length-3
    axis). Not the matmul form |a|^2 + |b|^2 - 2 a.b: its rounding depends on the matrix shapes, so
    a training batch split over processes (other padding) could flip a winner-take-all near-tie and
    break the equality of 1- and 2-process updates (tests/selfsrpe/test_training_distributed.py).
    """
    d = None
    for axis in range(3):
        diff = shape[..., axis, None] - observed[:, None, None, :, axis]
        d = diff * diff if d is None else d + diff * diff
    return d


def visible_score(posed: torch.Tensor, scales: torch.Tensor, observed: torch.Tensor, observed_mask: torch.Tensor,
                  config: ScoreConfig, rotations: torch.Tensor | None = None, up: torch.Tensor | None = None,
                  chunk: int = 128) -> torch.Tensor:
    """(K, H) scores (lower is better) of posed shapes against observed clouds.

    Args:
        posed: (K, H, M, 3) posed shapes, scales (K, H): camera frame, metres.
        observed: (K, N, 3) observed clouds, observed_mask (K, N) bool.
        rotations: (K, H, 3, 3) the hypotheses' rotations, needed by the upright term.
        up: (K, 3) world up in the camera frame, or None (no upright term).
    Returns:
        mean_obs min_vis d^2 + shape_weight * mean_vis min_obs d^2 (d truncated, in RMS radii of the cloud)
        + upright_weight * (1 - y . up). Differentiable in ``posed`` and ``rotations`` (the
        visibility mask is held fixed).
    """
    w = observed_mask.to(observed.dtype)
    count = w.sum(1).clamp_min(1.0)
    centre = (observed * w[..., None]).sum(1) / count[:, None]
    rms = ((((observed - centre[:, None]) ** 2).sum(-1) * w).sum(1) / count).sqrt().clamp_min(1e-6)  # (K,)
    obs = (observed - centre[:, None]) / rms[:, None, None]
    shape = (posed - centre[:, None, None]) / rms[:, None, None, None]
    vis = visible_mask(posed, scales, config.grid_cells, config.depth_tolerance)  # (K, H, M)
    cap = config.truncation ** 2
    terms = []
    for start in range(0, posed.shape[1], chunk):  # bounded memory: K x chunk x M x N distances
        part, part_vis = shape[:, start:start + chunk], vis[:, start:start + chunk]
        d = _squared_distances(part, obs).clamp_max(cap)  # (K, h, M, N)
        # observed -> visible shape; a hypothesis that shows nothing gets the cap everywhere
        obs_to_shape = d.masked_fill(~part_vis[..., None], cap).min(2).values  # (K, h, N)
        obs_term = (obs_to_shape * w[:, None]).sum(-1) / count[:, None]
        shape_to_obs = d.masked_fill(~observed_mask[:, None, None, :], cap).min(3).values  # (K, h, M)
        visf = part_vis.to(d.dtype)
        terms.append(obs_term + config.shape_weight * (shape_to_obs * visf).sum(-1) / visf.sum(-1).clamp_min(1.0))
    score = torch.cat(terms, dim=1)
    if config.upright_weight > 0 and up is not None:
        if rotations is None:
            raise ValueError("visible_score: the upright term needs the hypotheses' rotations")
        alignment = torch.einsum("khi,ki->kh", rotations[..., :, 1], up.to(rotations.dtype))
        score = score + config.upright_weight * (1.0 - alignment)
    return score
