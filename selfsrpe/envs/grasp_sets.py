"""Per-instance parallel-jaw grasp sets in the object frame, from an estimated shape.

Object frame: the NOCS axes (y up for upright categories) with the NOCS origin, in metres: a
point ``p_obj = scale * p_nocs``, so ``p_cam = rotation @ p_obj + translation`` with the
estimate's rigid part. The grasps are derived from the shape the estimate carries (the category
prior for the centroid and ICP baselines, the network's reconstruction, the true shape for the
oracle), never from a ground-truth mesh read here. ``GraspActionAdapter.grasp_shape`` can join to
it the instance's observed points that lie near it (``GraspSetConfig.observed_points``, off by
default): the opening, the depth and the collision test (steps 3-5) then also clear what the
camera saw.

Grasp frame (``simgen.envs.gripper_geometry``): origin at the TCP, midway between the finger
pads, 1 cm behind the fingertips; z the approach direction (gripper -> object); y the closing
axis (pads at y = ±width / 2); x = y × z. A grasp pose is the (4, 4) grasp -> object transform.

Generator (vectorised numpy, some tens of milliseconds per instance for 512 shape points):

1. Approach directions z: the 6 axis directions and the 8 cube diagonals of the object frame;
   closing axes y at ``closing_angles`` angles in [0, pi) about each z; plus the caller's
   ``extra_directions`` (the adapter's world near-vertical ones) with ``extra_closing_angles``
   each; and, given ``up``, only those within the caller's ``max_approach_up``.
2. Lateral offsets of the TCP line along y, ``lateral_step`` apart across the shape, so
   off-centre pinches (a bowl's wall, a mug's rim, a laptop's edge) exist beside centred ones;
   and up to ``max_x_offsets`` offsets along x (across the fingers, ``x_offset_step`` apart), so
   a grasp can also sit beside the centre in that direction (a camera's body beside its lens;
   cameras and laptops only).
3. Depth: the fingertips go ``reach`` past the first shape point met along z inside the closing
   footprint (|x| <= finger_width / 2, |y| < max_opening / 2), capped at the last one (the
   object's far side); a candidate whose tips would go less than ``min_reach`` past the first
   point (a thin plate met face-on) is dropped.
4. Contact: the shape points between the pads at full opening (|x| <= finger_width / 2, z
   within the fingers' span, |y| < max_opening / 2). A candidate needs ``min_points`` of them
   and a contact width (their extent along y) in [``min_contact_width``, max_opening -
   ``max_contact_clearance``]. The TCP is then moved to the middle of the contact and the
   opening set to the contact width plus ``width_clearance`` a side (3 cm: the simulated
   approach aborts on any touch, the target's included, and an estimate's surface lies a
   couple of centimetres off the true one; rounded up to ``width_quantum``, at most max_opening).
5. Collision: no point of the dense shape inside the palm or finger boxes
   (``GripperGeometry.points_inside``) grown by ``collision_margin`` at that opening. The dense
   shape is every shape point (up to ``collision_points``) plus midpoints to near neighbours
   (``densify``): 512 samples of a laptop lie about 1 cm apart, and in the oracle's clutter
   runs fingers passed between them into the surface (``collision_approach`` on the target).
   The margin covers the simulator's convex decompositions, a little fatter than the shape.

6. Antipodal alignment (``antipodal_alignment``): the shape's unsigned normals (``unsigned_normals``,
   a PCA of each point's nearest neighbours) at the two patches the closing pads meet first (the
   points between the pads within ``contact_band`` of each side's outermost one); the grasp's
   alignment is the smaller over the two sides of the mean |normal . closing axis|. A parallel
   jaw holds by friction, so a patch sloped beyond the friction cone (35 degrees for the
   simulator's 0.7 x 1.0 friction) squeezes the object out or lets it slide. ``min_antipodal``
   drops grasps below it (0.8 by default; ``configs/planner_unfiltered.yaml`` turns it off).

Quality in [0, 1], the mean of: support (points between the pads over the best candidate's),
centrality (Gaussian in the TCP's distance to the shape's box centre, sigma = a quarter of the
box diagonal) and the category's emphasis (``category_emphasis``), plus ``antipodal_weight`` times
the antipodal alignment (weight 0 by default: as a ranking term it changed nothing measurable).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from simgen import Y_SYMMETRIC_CATEGORIES
from simgen.config import ConfigError
from simgen.envs.gripper_geometry import FRANKA_LIKE, GripperGeometry
from simgen.transforms import make_transform

#: Categories that stand upright in the NOCS frame (y up), so top-down is approach along -y.
UPRIGHT_CATEGORIES = Y_SYMMETRIC_CATEGORIES | {"mug"}


@dataclasses.dataclass(frozen=True)
class GraspSetConfig:
    """Settings of ``make_grasp_set`` (lengths in metres)."""

    closing_angles: int = 4
    lateral_step: float = 0.015
    reach: tuple[float, ...] = (0.02, 0.035, 0.05)
    min_reach: float = 0.01
    min_points: int = 4
    min_contact_width: float = 0.005
    max_contact_clearance: float = 0.01
    #: Clearance a side between the shape's contact and each pad at the opening (m). The network's
    #: fingers met its targets 1.6-3.7 cm (median 2.4 cm) from its posed shapes; with 0.03 instead
    #: of 0.02, on the benchmark's seed 0 (docs/grasping.md), approach contacts of the network on
    #: packed fell from 47 to 35 in 40 rounds (grasp success 61.5 % -> 65.5 %, 16 more objects
    #: removed), and the oracle removed more objects at about the same success rate (packed, 40
    #: rounds: 191 -> 223 at 96.0 % -> 95.3 %; pile, 80 rounds: 119 -> 135 at 88.8 % both).
    width_clearance: float = 0.03
    width_quantum: float = 0.005
    shape_points: int = 512
    collision_margin: float = 0.008
    #: The final collision test (step 5) uses every shape point (up to ``collision_points``) plus
    #: the midpoints to each one's ``densify_neighbours`` nearest neighbours that are at most
    #: ``densify_max_gap`` times the median neighbour distance away: 512 samples of a laptop are
    #: about 1 cm apart, so a finger could pass between them through the surface.
    collision_points: int = 2048
    #: Closing axes about each of ``make_grasp_set``'s ``extra_directions``.
    extra_closing_angles: int = 8
    densify_neighbours: int = 4
    densify_max_gap: float = 2.5
    #: Offsets of the TCP along the grasp's x (across the fingers), so a grasp can also sit off the
    #: shape's centre in that direction (a camera's body beside its lens, a laptop edge away from
    #: its middle): ``x_offset_step`` apart, at most ``max_x_offsets`` of them, centred; for the
    #: categories in ``x_offset_categories`` only (an off-axis pinch of a round body slides out).
    x_offset_step: float = 0.03
    max_x_offsets: int = 5
    x_offset_categories: tuple[str, ...] = ("camera", "laptop")
    #: Drop grasps whose TCP lies farther than this (m) from the shape's box centre; None (the
    #: default) keeps them all. Once lifted, the object hangs from the pads on that lever arm and
    #: twists out: in the oracle's pile rounds on tuning seeds 201-230, laptop grasps 16.5 cm or
    #: more from the centre failed in 19 of 32 attempts, nearer ones in 1 of 25. As a limit of
    #: 0.16 m it raised pile grasp success but removed fewer objects (rounds end when nothing is
    #: feasible), so it is off by default; docs/grasping.md has the figures.
    max_centre_distance: float | None = None
    #: ``antipodal_alignment``: normals from this many nearest shape points, contact patches this
    #: deep (m).
    normal_neighbours: int = 12
    contact_band: float = 0.005
    #: Weight of ``antipodal_alignment`` in the quality, beside support, centrality and the
    #: category's emphasis (weight 1 each); 0 leaves it out.
    antipodal_weight: float = 0.0
    #: Drop grasps whose ``antipodal_alignment`` is below this (0.8: the mean patch within about
    #: 37 degrees of square to the pads); None keeps them all. With the world's near-vertical
    #: approaches (``BestGraspPolicy(vertical_approach=True)``) it raised the oracle's grasp
    #: success on tuning seeds 201-215 from 66.7 % to 92.3 % on pile and 89.4 % to 96.4 % on
    #: packed, and it removed more objects, not fewer (docs/grasping.md).
    min_antipodal: float | None = 0.8
    #: ``GraspActionAdapter.grasp_shape`` adds up to this many of the instance's observed points,
    #: moved into the estimate's NOCS frame, to the estimated shape before generating (0, the
    #: default: the estimate alone). The opening, the depth and the collision test then also clear
    #: what the camera saw. The recipes' Kinect-like depth noise scatters those points by about a
    #: centimetre (median) about the surface, so in effect the shape grows where the object was
    #: seen. It helps an estimate that sits off the surface and costs an exact one grasps on
    #: tight objects. Paired runs on this machine (docs/grasping.md; ``configs/planner_observed.yaml``
    #: sets 512): the network on packed tuning seeds 1-2, 24 rounds, 60.0 % (75/125) -> 69.9 %
    #: (93/133) and 18 more objects removed; the oracle on pile, seed 0, 80 rounds, 84.6 %
    #: (115/136) -> 80.2 % (101/126) and 14 fewer.
    observed_points: int = 0
    #: Of those, only the points within this distance (m) of the estimated shape join it: the
    #: detector's masks bleed onto the table and the neighbours, and a neighbour's point above
    #: the target would set the grasp's depth.
    observed_max_gap: float = 0.02

    def __post_init__(self) -> None:
        if not self.observed_max_gap > 0:
            raise ConfigError(f"observed_max_gap: must be > 0, got {self.observed_max_gap}")
        if self.observed_points < 0:
            raise ConfigError(f"observed_points: must be >= 0, got {self.observed_points}")
        if self.min_antipodal is not None and not 0.0 <= self.min_antipodal <= 1.0:
            raise ConfigError(f"min_antipodal: must lie in [0, 1] (or null), got {self.min_antipodal}")
        if self.antipodal_weight < 0:
            raise ConfigError(f"antipodal_weight: must be >= 0, got {self.antipodal_weight}")


@dataclasses.dataclass
class GraspSet:
    """G grasps of one instance, best quality first.

    Attributes:
        poses: (G, 4, 4) float64 grasp -> object transforms (object frame: NOCS axes, metres).
        widths: (G,) float64 opening widths, metres.
        quality: (G,) float64 in [0, 1].
        contact_width: (G,) float64 extent of the shape between the pads along the closing axis, m.
        support: (G,) int64 shape points between the pads.
        antipodal: (G,) float64 in [0, 1], ``antipodal_alignment``: how squarely the shape's
            surface faces the pads where they will touch it (1: both contact patches face along
            the closing axis).
    """

    poses: np.ndarray
    widths: np.ndarray
    quality: np.ndarray
    contact_width: np.ndarray
    support: np.ndarray
    antipodal: np.ndarray

    def __len__(self) -> int:
        return len(self.widths)

    @classmethod
    def empty(cls) -> "GraspSet":
        return cls(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, np.int64), np.zeros(0))


def approach_directions() -> np.ndarray:
    """(14, 3) unit approach directions in the object frame: ±x, ±y, ±z and the 8 diagonals."""
    axes = np.concatenate([np.eye(3), -np.eye(3)])
    signs = np.array([[a, b, c] for a in (1, -1) for b in (1, -1) for c in (1, -1)], float) / np.sqrt(3.0)
    return np.concatenate([axes, signs])


def grasp_rotations(directions: np.ndarray, closing_angles: int) -> np.ndarray:
    """(D * closing_angles, 3, 3) grasp -> object rotations, columns (x, y, z): z each direction,
    y at angles k * pi / closing_angles about it from a fixed perpendicular, x = y × z."""
    z = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    helper = np.where(np.abs(z[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    u = np.cross(z, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(z, u)
    angles = np.arange(closing_angles) * np.pi / closing_angles
    y = np.cos(angles)[None, :, None] * u[:, None] + np.sin(angles)[None, :, None] * v[:, None]
    z = np.broadcast_to(z[:, None], y.shape)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1).reshape(-1, 3, 3)


def category_emphasis(category: str, rotations: np.ndarray, contact_width: np.ndarray,
                      points: np.ndarray) -> np.ndarray:
    """(G,) in [0, 1]: how much a category favours each grasp (rotations (G, 3, 3), object frame).

    Upright categories: top-down (approach along -y) 1, side 0.5, from below 0. Laptop: thin
    pinches of the lid or base (contact width < 3 cm) 1, others 0.3. Camera: closing across its
    thinnest box axis (|y . thin axis|). Others 0.5.
    """
    approach, closing = rotations[:, :, 2], rotations[:, :, 1]
    if category in UPRIGHT_CATEGORIES:
        return 0.5 * (1.0 - approach[:, 1])
    if category == "laptop":
        return np.where(contact_width < 0.03, 1.0, 0.3)
    if category == "camera":
        thin_axis = np.argmin(points.max(axis=0) - points.min(axis=0))
        return np.abs(closing[:, thin_axis])
    return np.full(len(rotations), 0.5)


def between_pads(q: np.ndarray, half_width: np.ndarray, gripper: GripperGeometry) -> np.ndarray:
    """(C, N) bool: grasp-frame points q (C, N, 3) in the closing region at half-openings (C,)."""
    z_low = gripper.tip_beyond_tcp - gripper.finger_length
    return ((np.abs(q[..., 0]) <= gripper.finger_width / 2) & (q[..., 2] >= z_low)
            & (q[..., 2] <= gripper.tip_beyond_tcp) & (np.abs(q[..., 1]) < half_width[:, None]))


def _extent(values: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row-wise min and max of ``values`` (C, N) where ``mask``; +inf / -inf for empty rows."""
    return np.where(mask, values, np.inf).min(axis=1), np.where(mask, values, -np.inf).max(axis=1)


def gripper_bounds(gripper: GripperGeometry, width: float, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(3,) low and high corners, grasp frame, of the box around the palm and fingers at ``width``."""
    boxes = gripper.boxes(width)
    low = np.min([c - h for c, h in boxes], axis=0) - margin
    high = np.max([c + h for c, h in boxes], axis=0) + margin
    return low, high


def gripper_collides(q: np.ndarray, widths: np.ndarray, gripper: GripperGeometry, margin: float = 0.0) -> np.ndarray:
    """(C,) int: how many of the grasp-frame points q (C, N, 3) lie inside the gripper boxes
    (``GripperGeometry.points_inside``) at each candidate's opening (C,). Only the points inside
    the gripper's bounding box (at full opening) are handed to ``points_inside``."""
    low, high = gripper_bounds(gripper, gripper.max_opening, margin)
    near = np.all((q >= low) & (q <= high), axis=-1)  # (C, N)
    counts = np.zeros(len(q), dtype=np.int64)
    rows, cols = np.nonzero(near)
    for width in np.unique(widths[rows]):
        pick = widths[rows] == width
        inside = gripper.points_inside(q[rows[pick], cols[pick]], float(width), margin=margin)
        counts += np.bincount(rows[pick][inside], minlength=len(q))
    return counts


def unsigned_normals(points: np.ndarray, neighbours: int) -> np.ndarray:
    """(N, 3) unit surface normals of ``points`` (N, 3), up to sign: the least-variance direction
    of each point's ``neighbours`` nearest neighbours (itself included). The sign does not matter
    to ``antipodal_alignment``, and orienting normals of a thin wall (a laptop lid, a bowl) from
    points alone is unreliable."""
    points = np.asarray(points, dtype=np.float64)
    k = min(max(neighbours, 3), len(points))
    if k < 3:
        return np.tile([0.0, 0.0, 1.0], (len(points), 1))
    _, index = cKDTree(points).query(points, k=k)
    local = points[index] - points[index].mean(axis=1, keepdims=True)  # (N, k, 3)
    _, vectors = np.linalg.eigh(np.einsum("nki,nkj->nij", local, local))
    return vectors[:, :, 0]  # eigenvalues ascending: the first is the normal


def antipodal_alignment(q: np.ndarray, between: np.ndarray, normal_y: np.ndarray, band: float,
                        extent: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """(C,) in [0, 1]: for grasp-frame shape points q (C, N, 3), ``between`` (C, N) the ones between
    the pads and ``normal_y`` (C, N) the |closing-axis component| of their unit normals, the smaller
    over the two sides of the mean |n_y| of the points within ``band`` (m) of that side's outermost
    point (the patch a closing pad meets first). 1: both patches face the pads squarely, as an
    antipodal grasp needs; low: the pads meet sloped faces and squeeze the object out or slide
    off it (a wedge, a cylinder pinched off its axis). 0 where a side has no point. ``extent``: the
    (C,) lowest and highest y of the points between the pads, when the caller has them already."""
    low, high = _extent(q[..., 1], between) if extent is None else extent
    sides = []
    for patch in (between & (q[..., 1] >= high[:, None] - band), between & (q[..., 1] <= low[:, None] + band)):
        count = patch.sum(axis=1)
        sides.append(np.where(count > 0, np.where(patch, normal_y, 0.0).sum(axis=1) / np.maximum(count, 1), 0.0))
    return np.minimum(*sides)


def even_rows(total: int, count: int) -> np.ndarray:
    """Indices of min(count, total) of ``total`` rows at an even stride, in order (no randomness)."""
    n = min(count, total)
    return (np.arange(n) * total) // n


def densify(points: np.ndarray, neighbours: int, max_gap: float) -> np.ndarray:
    """(N + K, 3) ``points`` (N, 3) and the midpoints to each point's ``neighbours`` nearest
    neighbours that lie within ``max_gap`` times the median nearest-neighbour distance (no
    midpoints across gaps: between a laptop's lid and base, a mug's handle and body)."""
    points = np.asarray(points, dtype=np.float64)
    if neighbours < 1 or len(points) < 2:
        return points
    k = min(neighbours, len(points) - 1)
    distances, index = cKDTree(points).query(points, k=k + 1)
    distances, index = distances[:, 1:], index[:, 1:]
    limit = max_gap * float(np.median(distances[:, 0]))
    rows, cols = np.nonzero((distances <= limit) & (index > np.arange(len(points))[:, None]))  # each pair once
    return np.concatenate([points, (points[rows] + points[index[rows, cols]]) / 2])


def make_grasp_set(shape: np.ndarray, scale: float, category: str, gripper: GripperGeometry = FRANKA_LIKE,
                   config: GraspSetConfig = GraspSetConfig(), extra_directions: np.ndarray | None = None,
                   up: np.ndarray | None = None, max_approach_up: float = 1.0) -> GraspSet:
    """The grasps of one instance from its NOCS shape (N, 3) and scale (m); see the module docstring.

    ``extra_directions`` (E, 3), object frame: more approach directions beside the 14 fixed ones,
    each with ``extra_closing_angles`` closing axes (the adapter passes the world's straight-down
    directions through the estimated pose: an object lying tilted in a pile has few fixed
    directions near vertical, and tilted approaches slip).

    ``up`` (3,), object frame, with ``max_approach_up``: generate only the approach directions z
    with z . up <= ``max_approach_up`` (the adapter passes the world's up through the estimated
    pose and its from-below limit, so no work goes into grasps it would reject). Support is then
    normalised over the kept directions' candidates."""
    shape = np.asarray(shape, dtype=np.float64).reshape(-1, 3)
    if len(shape) == 0 or not scale > 0:
        return GraspSet.empty()
    stride = even_rows(len(shape), config.shape_points)
    points = shape[stride] * float(scale)
    centre = (points.max(axis=0) + points.min(axis=0)) / 2
    diagonal = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    rotations = grasp_rotations(approach_directions(), config.closing_angles)  # (F, 3, 3)
    if extra_directions is not None and len(extra_directions):
        extra = grasp_rotations(np.asarray(extra_directions, np.float64).reshape(-1, 3), config.extra_closing_angles)
        rotations = np.concatenate([rotations, extra])
    if up is not None:  # only approaches the caller's from-below test would keep
        rotations = rotations[rotations[:, :, 2] @ np.asarray(up, np.float64) <= max_approach_up]
        if len(rotations) == 0:
            return GraspSet.empty()
    # float32 for the (candidates, points) work: millimetre decisions, half the memory traffic
    local = np.einsum("nj,fjk->fnk", points - centre, rotations).astype(np.float32)  # (F, N, 3) about the centre

    reach_half = np.max(np.linalg.norm(points - centre, axis=1))
    steps = int(np.floor(reach_half / config.lateral_step))
    x_steps = min(int(np.floor(reach_half / config.x_offset_step)), max(0, config.max_x_offsets - 1) // 2)
    if category not in config.x_offset_categories:
        x_steps = 0
    offsets_y, offsets_x = (a.reshape(-1) for a in np.meshgrid(config.lateral_step * np.arange(-steps, steps + 1),
                                                              config.x_offset_step * np.arange(-x_steps, x_steps + 1),
                                                              indexing="ij"))  # (O,) TCP offsets along y and x
    half_open = gripper.max_opening / 2
    y_rel = local[:, None, :, 1] - offsets_y[None, :, None].astype(np.float32)  # (F, O, N)
    x_rel = local[:, None, :, 0] - offsets_x[None, :, None].astype(np.float32)
    footprint = (np.abs(x_rel) <= gripper.finger_width / 2) & (np.abs(y_rel) < half_open)
    first, last = (np.where(footprint, local[:, None, :, 2], s * np.inf) for s in (1, -1))
    first, last = first.min(axis=2), last.max(axis=2)  # (F, O)
    tips = np.minimum(first[..., None] + np.asarray(config.reach)[None, None], last[..., None])  # (F, O, D)
    # Fingertips that only touch the first surface (a thin plate met face-on) hold nothing.
    f_idx, o_idx, d_idx = np.nonzero(np.isfinite(tips) & (tips >= first[..., None] + config.min_reach))
    if len(f_idx) == 0:
        return GraspSet.empty()
    tcp = np.stack([offsets_x[o_idx], offsets_y[o_idx], tips[f_idx, o_idx, d_idx] - gripper.tip_beyond_tcp], axis=1)
    q = local[f_idx] - tcp[:, None, :].astype(np.float32)  # (C, N, 3) points in each candidate's grasp frame

    between = between_pads(q, np.full(len(q), half_open), gripper)
    low, high = _extent(q[..., 1], between)
    contact = high - low
    max_contact = gripper.max_opening - config.max_contact_clearance
    keep = (between.sum(axis=1) >= config.min_points) & (contact >= config.min_contact_width) & (contact <= max_contact)
    if not keep.any():
        return GraspSet.empty()
    f_idx, tcp, q, low, high, contact = f_idx[keep], tcp[keep], q[keep], low[keep], high[keep], contact[keep]
    shift = (low + high) / 2  # centre the TCP on the contact
    tcp[:, 1] += shift
    q[..., 1] -= shift[:, None]
    quanta = np.ceil((contact + 2 * config.width_clearance) / config.width_quantum - 1e-9)
    widths = np.minimum(gripper.max_opening, quanta * config.width_quantum)

    dense_stride = even_rows(len(shape), config.collision_points)
    dense = densify(shape[dense_stride] * float(scale), config.densify_neighbours, config.densify_max_gap) - centre
    collides = gripper_collides(q, widths, gripper, config.collision_margin) > 0  # the sparse points first: cheap
    rest = np.flatnonzero(~collides)
    chunk = max(1, 4_000_000 // max(len(dense), 1))
    for start in range(0, len(rest), chunk):
        part = rest[start:start + chunk]
        q_dense = (np.einsum("nj,cjk->cnk", dense, rotations[f_idx[part]]) - tcp[part, None, :]).astype(np.float32)
        collides[part] = gripper_collides(q_dense, widths[part], gripper, config.collision_margin) > 0
    between = between_pads(q, widths / 2, gripper)
    low, high = _extent(q[..., 1], between)
    support = between.sum(axis=1)
    keep = ~collides & (support >= config.min_points) & (high - low <= max_contact)
    if not keep.any():
        return GraspSet.empty()
    f_idx, tcp, widths, support, contact = f_idx[keep], tcp[keep], widths[keep], support[keep], (high - low)[keep]
    low, high = low[keep], high[keep]

    R = rotations[f_idx]
    normals = unsigned_normals(points, config.normal_neighbours)
    normal_y = np.abs(np.einsum("nj,cj->cn", normals, R[:, :, 1])).astype(np.float32)  # (C, N)
    antipodal = antipodal_alignment(q[keep], between[keep], normal_y, config.contact_band, (low, high))
    if config.min_antipodal is not None:
        square = antipodal >= config.min_antipodal
        if not square.any():
            return GraspSet.empty()
        f_idx, tcp, widths, support, contact, antipodal, R = (a[square] for a in (f_idx, tcp, widths, support, contact,
                                                                                  antipodal, R))
    positions = centre + np.einsum("cjk,ck->cj", R, tcp)
    if config.max_centre_distance is not None:
        near = np.linalg.norm(positions - centre, axis=1) <= config.max_centre_distance
        if not near.any():
            return GraspSet.empty()
        R, positions, tcp, widths, support, contact, antipodal = (a[near] for a in (R, positions, tcp, widths, support,
                                                                                    contact, antipodal))
    centrality = np.exp(-0.5 * (np.linalg.norm(positions - centre, axis=1) / (0.25 * diagonal)) ** 2)
    quality = (support / support.max() + centrality + category_emphasis(category, R, contact, points)
               + config.antipodal_weight * antipodal) / (3 + config.antipodal_weight)
    order = np.argsort(-quality, kind="stable")
    poses = np.stack([make_transform(R[i], positions[i]) for i in order]) if len(order) else np.zeros((0, 4, 4))
    return GraspSet(poses=poses, widths=widths[order], quality=quality[order], contact_width=contact[order],
                    support=support[order].astype(np.int64), antipodal=antipodal[order].astype(np.float64))
