"""Per-instance metrics of category-level pose, size and shape (NOCS / SPD conventions).

Pure functions, no file I/O. Frames and units (DESIGN.md):

- A pose maps the NOCS frame into the camera frame, ``p_cam = s * R @ p_nocs + t``: ``R`` (3, 3)
  rotation, ``t`` (3,) metres, ``s`` the bounding-box diagonal in metres.
- ``size`` is the (3,) NOCS-frame box extents (norm 1); the metric box has extents ``s * size``,
  is centred at ``t`` and oriented by ``R``.
- Symmetry about the NOCS y axis (bottle, bowl, can; a mug whose handle is not visible) is a flag
  that the caller takes from the ground truth (``InstanceGroundTruth.symmetric_about_y``).

Reference code checked (hughw19/NOCS_CVPR2019 ``utils.py`` and its port mentian/object-deformnet
``lib/utils.py``, the SPD evaluation):

- ``compute_RT_degree_cm_symmetry`` / ``compute_RT_errors``: rotation error
  ``arccos((tr(R1 R2^T) - 1) / 2)``; for y-symmetric objects ``arccos(y1 . y2)`` with ``yi = Ri @ e_y``;
  translation error ``||T1 - T2|| * 100`` (cm). SPD clips the cosine to [-1, 1]. Here the same
  angles are computed with ``atan2(sin, cos)``, which equals the arccos value up to round-off but
  stays exact near 0° (a perfect estimate gives 0, not 1e-6°).
- ``compute_3d_iou_new`` / ``compute_3d_IoU``: the *legacy* IoU (see :func:`iou_3d_legacy_nocs`). The
  IoU reported here is instead the exact IoU of the two oriented boxes (:func:`iou_3d`): the volume
  of their convex intersection by the divergence theorem over its clipped boundary segments,
  vectorised over all pairs of a data set (:func:`iou_3d_pairs`), with NOCS's symmetric-class search
  over turns of the prediction about its own y axis on a 5° grid.
- ``lib/nn_distance`` + ``ChamferLoss`` (SPD): squared nearest-neighbour distances, mean per
  direction, the two directions summed (see :func:`chamfer_distance`).
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np
from scipy.spatial import cKDTree

from selfsrpe.geometry.transforms import rotation_about_y, rotation_angle

#: Corner signs in the order of NOCS ``get_3d_bbox``: (+,+,+), (+,+,-), (-,+,+), (-,+,-), (+,-,+),
#: (+,-,-), (-,-,+), (-,-,-). The legacy IoU depends on this order (it compares corners by index).
NOCS_CORNER_SIGNS = np.array(
    [[1, 1, 1], [1, 1, -1], [-1, 1, 1], [-1, 1, -1], [1, -1, 1], [1, -1, -1], [-1, -1, 1], [-1, -1, -1]], dtype=float)

#: Angles of the symmetric-class search of the correct IoU: the predicted box is turned about its
#: own y axis by k * 180° / n, k = 0..n-1 (5° steps for n = 36). A box is unchanged by a half turn
#: about its own axis, so this half-turn grid equals a 2n-step grid over the full turn.
SYMMETRY_ROTATIONS = 36

#: Rotations of the legacy NOCS symmetric loop: 2*pi*i/20, i = 0..19 (``compute_3d_iou_new``).
LEGACY_NOCS_ROTATIONS = 20


class BoxPose(Protocol):
    """Anything with a pose and a size: ``InstanceEstimate``, ``InstanceGroundTruth``, ..."""

    rotation: np.ndarray  # (3, 3) NOCS -> camera
    translation: np.ndarray  # (3,) metres, camera frame
    scale: float  # bounding-box diagonal, metres
    size: np.ndarray  # (3,) NOCS extents


# ---------------------------------------------------------------------------------------------
# Pose errors
# ---------------------------------------------------------------------------------------------

def rotation_errors_deg(R_pred: np.ndarray, R_gt: np.ndarray, symmetric_about_y) -> np.ndarray:
    """Pairwise rotation errors in degrees, in [0, 180].

    Args:
        R_pred: (P, 3, 3) predicted NOCS -> camera rotations.
        R_gt: (G, 3, 3) ground-truth rotations.
        symmetric_about_y: (G,) bool (or a scalar bool for all): when set for ground truth j, the
            error is the angle between the rotated y axes ``R_pred @ e_y`` and ``R_gt @ e_y`` (NOCS:
            arccos of y_pred . y_gt), otherwise the geodesic angle of ``R_pred @ R_gt^T``.

    Returns:
        (P, G) float64 degrees.
    """
    Rp = np.asarray(R_pred, dtype=np.float64).reshape(-1, 3, 3)
    Rg = np.asarray(R_gt, dtype=np.float64).reshape(-1, 3, 3)
    sym = np.broadcast_to(np.asarray(symmetric_about_y, dtype=bool), (len(Rg),))
    # Geodesic angle of D = Rp Rg^T: cos = (tr D - 1) / 2, sin = |vee(D - D^T)| / 2.
    D = np.einsum("pik,gjk->pgij", Rp, Rg)
    geodesic = rotation_angle(D)
    # Angle between the y axes (columns 1), normalised as in NOCS.
    yp = Rp[:, :, 1] / np.linalg.norm(Rp[:, :, 1], axis=-1, keepdims=True)
    yg = Rg[:, :, 1] / np.linalg.norm(Rg[:, :, 1], axis=-1, keepdims=True)
    cos_y = yp @ yg.T
    sin_y = np.linalg.norm(np.cross(yp[:, None, :], yg[None, :, :]), axis=-1)
    axis_angle = np.arctan2(sin_y, cos_y)
    return np.degrees(np.where(sym[None, :], axis_angle, geodesic))


def rotation_error_deg(R_pred: np.ndarray, R_gt: np.ndarray, symmetric_about_y: bool) -> float:
    """Rotation error in degrees between two (3, 3) rotations; see :func:`rotation_errors_deg`."""
    return float(rotation_errors_deg(R_pred, R_gt, bool(symmetric_about_y))[0, 0])


def translation_errors_cm(t_pred: np.ndarray, t_gt: np.ndarray) -> np.ndarray:
    """(P, G) pairwise Euclidean distances in centimetres between (P, 3) and (G, 3) metre positions."""
    tp = np.asarray(t_pred, dtype=np.float64).reshape(-1, 3)
    tg = np.asarray(t_gt, dtype=np.float64).reshape(-1, 3)
    return 100.0 * np.linalg.norm(tp[:, None, :] - tg[None, :, :], axis=-1)


def translation_error_cm(t_pred: np.ndarray, t_gt: np.ndarray) -> float:
    """Euclidean distance in centimetres between two (3,) positions given in metres."""
    return float(translation_errors_cm(t_pred, t_gt)[0, 0])


def relative_scale_error(s_pred: float, s_gt: float) -> float:
    """|s_pred - s_gt| / s_gt for bounding-box diagonals (dimensionless; as SPD's compute_sRT_errors)."""
    return float(abs(float(s_pred) - float(s_gt)) / float(s_gt))


# ---------------------------------------------------------------------------------------------
# Boxes
# ---------------------------------------------------------------------------------------------

def box_corners(scale: float, size: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(8, 3) camera-frame corners (metres) of the metric box ``scale * size`` posed by (R, t).

    Corner order is NOCS ``get_3d_bbox`` (:data:`NOCS_CORNER_SIGNS`).
    """
    local = NOCS_CORNER_SIGNS * (float(scale) * np.asarray(size, dtype=np.float64).reshape(3) / 2.0)
    return local @ np.asarray(R, dtype=np.float64).reshape(3, 3).T + np.asarray(t, dtype=np.float64).reshape(3)


def _as_batch(x, shape: tuple[int, ...]) -> np.ndarray:
    """float64 array of shape (K, *shape) from one item or a batch."""
    a = np.asarray(x, dtype=np.float64)
    return a.reshape((-1,) + shape)


def _face_tables():
    """Index tables of a box's 6 faces, planes ordered +x, +y, +z, -x, -y, -z.

    Returns:
        quad (6, 4, 2): in-plane corner signs along (e_{k+1}, e_{k+2}), counter-clockwise about the
            outward normal; sides (6, 4): the planes bounding each face; edge_side (6, 4): the side
            plane containing edge corner e -> corner e+1.
    """
    quad, sides, edge_side = [], [], []
    ccw = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
    for f in range(6):
        k, positive = f % 3, f < 3
        a, b = (k + 1) % 3, (k + 2) % 3
        quad.append(ccw if positive else ccw[::-1])
        sides.append([a, b, a + 3, b + 3])
        edge_side.append([b, a + 3, b + 3, a] if positive else [b + 3, a + 3, b, a])
    return np.array(quad), np.array(sides), np.array(edge_side)


_FACE_QUAD, _FACE_SIDES, _EDGE_SIDE = _face_tables()


def _box_planes(half, R, t):
    """Face planes of boxes posed in a common frame by ``p = R @ p_box + t``.

    Args:
        half (K, 3) half extents, R (K, 3, 3), t (K, 3).

    Returns:
        normals (K, 6, 3) outward unit normals and offsets (K, 6) (the plane is n . p = offset), in
        the order +x, +y, +z, -x, -y, -z of the box's own axes.
    """
    axes = np.swapaxes(R, 1, 2)  # rows: the box axes in the common frame
    normals = np.concatenate([axes, -axes], axis=1)
    offsets = np.einsum("kfj,kj->kf", normals, t) + np.concatenate([half, half], axis=1)
    return normals, offsets


def _face_corners(half, R, t) -> np.ndarray:
    """(K, 6, 4, 3) face corners, counter-clockwise about the outward normals (plane order as
    :func:`_box_planes`)."""
    axes = np.swapaxes(R, 1, 2)
    k = np.arange(6) % 3
    centres = t[:, None, :] + np.where(np.arange(6) < 3, 1.0, -1.0)[None, :, None] * half[:, k, None] * axes[:, k]
    u = half[:, (k + 1) % 3, None] * axes[:, (k + 1) % 3]  # (K, 6, 3)
    v = half[:, (k + 2) % 3, None] * axes[:, (k + 2) % 3]
    return (centres[:, :, None, :] + _FACE_QUAD[None, :, :, :1] * u[:, :, None, :]
            + _FACE_QUAD[None, :, :, 1:] * v[:, :, None, :])


def _edge_tables():
    """The 12 edges of a box as (left face, right face, corner e of the left face): the edge runs
    from corner e to corner e+1 of the left face, counter-clockwise about the left face's normal
    (so clockwise about the right face's)."""
    edges = [(f, _EDGE_SIDE[f, e], e) for f in range(6) for e in range(4) if f < _EDGE_SIDE[f, e]]
    return np.array(edges)


_EDGES = _edge_tables()  # (12, 3)


def _dot(a, b):
    """Dot product over the leading (coordinate) axis of (3, ...) arrays."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    """Cross product over the leading (coordinate) axis of (3, ...) arrays."""
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _clip_intervals(start, direction, lo, hi, normals, offsets, active):
    """Cyrus-Beck: the part [lo, hi] of each segment ``start + s * direction`` inside half-spaces
    ``n . p <= offset``.

    Args:
        start, direction: (3, K, P) segments; lo, hi: (K, P) initial parameter bounds.
        normals: (3, K, P, Q), offsets: (K, P, Q), active: (K, P, Q) bool: Q half-spaces per segment.

    Returns:
        lo, hi, present ((K, P) bool: a non-empty part remains).
    """
    blocked = np.zeros(lo.shape, dtype=bool)
    for q in range(offsets.shape[-1]):  # few planes, many segments: loop over the planes
        n = normals[..., q]
        num = offsets[..., q] - _dot(start, n)
        den = _dot(direction, n)
        on = active[..., q]
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = num / den
        hi = np.where(on & (den > 0), np.minimum(hi, bound), hi)
        lo = np.where(on & (den < 0), np.maximum(lo, bound), lo)
        blocked |= on & (den == 0) & (num < 0)
    return lo, hi, (lo < hi) & ~blocked


def _segment_term(start, direction, lo, hi, present):
    """(3, K, P) half the cross product of each clipped segment's end points (0 where absent)."""
    lo, hi = np.where(present, lo, 0.0), np.where(present, hi, 0.0)
    return 0.5 * _cross(start + lo * direction, start + hi * direction)


def _intersection_volumes(half_a, R_ab, t_ab, half_b) -> np.ndarray:
    """(K,) exact volumes of A ∩ B, with A posed in B's (axis-aligned, centred) frame by (R_ab, t_ab).

    Divergence theorem: V = 1/3 sum over faces F of (plane offset d_F) x (area of F), and by Green's
    theorem each face's area vector is 1/2 sum over its oriented boundary segments of (start x end).
    Every boundary segment of the convex A ∩ B lies on two face planes: it is a piece of an edge of
    A clipped to B, of an edge of B clipped to A, or of a line (plane of A ∩ plane of B) clipped to
    both boxes (Cyrus-Beck intervals). So each segment is found once and credited to both its faces:
    V = 1/3 sum over segments of (d_L n_L - d_R n_R) . (1/2 start x end), L and R the faces on its
    left and right. No vertex ordering or point tolerance is involved, so thin slivers between nearly
    coincident faces come out right.

    Coincident planes (apart by at most 1e-8 of the larger half extent over B), as for identical or
    touching boxes: they do not clip segments lying on them, lines need two distinct planes, and a
    face of B on a face plane of A with the same outward normal is left to A's face (counted once).
    Treating nearly coincident planes as one costs at most that 1e-8 relative; planes just beyond it
    make the clipping ill-conditioned by about 1e-16 / 1e-8; the two balance near 1e-7 relative
    volume error at worst (checked against scipy's HalfspaceIntersection).
    """
    K = len(half_a)
    tol = 1e-8 * np.maximum(half_a.max(axis=1), half_b.max(axis=1))
    eye = np.broadcast_to(np.eye(3), (K, 3, 3))
    zero = np.zeros((K, 3))
    n_a, d_a = _box_planes(half_a, R_ab, t_ab)  # (K, 6, 3), (K, 6)
    n_b, d_b = _box_planes(half_b, eye, zero)
    # How far plane i of A and plane j of B can be apart over B (|p| <= |half_b|), per orientation.
    reach = np.linalg.norm(half_b, axis=1)[:, None, None]
    same = (np.linalg.norm(n_a[:, :, None] - n_b[:, None], axis=-1) * reach
            + np.abs(d_a[:, :, None] - d_b[:, None])) <= tol[:, None, None]
    opposite = (np.linalg.norm(n_a[:, :, None] + n_b[:, None], axis=-1) * reach
                + np.abs(d_a[:, :, None] + d_b[:, None])) <= tol[:, None, None]
    coincide = same | opposite  # (K, 6 of A, 6 of B)
    b_counted = ~same.any(axis=1)  # (K, 6): B's faces not left to a coincident face of A
    na, nb = np.moveaxis(n_a, -1, 0), np.moveaxis(n_b, -1, 0)  # (3, K, 6)
    weighted_a, weighted_b = na * d_a, nb * d_b  # d_F n_F, (3, K, 6)
    volume = np.zeros(K)

    # --- box edges, clipped by the other box's planes (except planes the edge lies on) ---------
    left, right, corner = _EDGES[:, 0], _EDGES[:, 1], _EDGES[:, 2]
    for corners, n_other, d_other, co, wl, counted in (
            (_face_corners(half_a, R_ab, t_ab), nb, d_b, coincide, weighted_a, np.ones((K, 6), bool)),
            (_face_corners(half_b, eye, zero), na, d_a, np.swapaxes(coincide, 1, 2), weighted_b, b_counted)):
        c = np.moveaxis(corners, -1, 0)  # (3, K, 6, 4)
        start = c[:, :, left, corner]  # (3, K, 12)
        direction = c[:, :, left, (corner + 1) % 4] - start
        active = ~(co[:, left, :] | co[:, right, :])  # (K, 12, 6)
        lo, hi, present = _clip_intervals(start, direction, np.zeros((K, 12)), np.ones((K, 12)),
                                          np.broadcast_to(n_other[:, :, None, :], (3, K, 12, 6)),
                                          np.broadcast_to(d_other[:, None, :], (K, 12, 6)), active)
        term = _segment_term(start, direction, lo, hi, present)
        weight = np.where(counted[:, left], wl[:, :, left], 0.0) - np.where(counted[:, right], wl[:, :, right], 0.0)
        volume += np.sum(_dot(weight, term), axis=1)

    # --- lines plane f of A ∩ plane j of B, direction n_f x n_j (face f of A on the left) ------
    nf, nj = na[:, :, :, None], nb[:, :, None, :]  # (3, K, 6, 1), (3, K, 1, 6)
    direction = _cross(nf, nj)  # (3, K, 6, 6)
    tt = _dot(direction, direction)
    # Credit to A's face f unless j lies on f or on a side of f (that boundary is then an edge of
    # f); to B's face j likewise, and unless j is left to a coincident face of A.
    on_a = ~coincide & ~coincide[:, _FACE_SIDES, :].any(axis=2)
    on_b = ~coincide & ~coincide[:, :, _FACE_SIDES].any(axis=3) & b_counted[:, None, :]
    exists = (tt > 1e-24) & (on_a | on_b)  # (nearly) parallel planes meet out of reach
    w = d_a[None, :, :, None] * nj - d_b[None, :, None, :] * nf
    with np.errstate(divide="ignore", invalid="ignore"):
        start = np.where(exists, _cross(w, direction) / tt, 0.0)  # a point on both planes
    direction = np.where(exists, direction, 0.0)
    # Clipped by the 4 side planes of f (A) and of j (B), except planes the line lies on.
    sides_n = np.concatenate([np.broadcast_to(na[:, :, _FACE_SIDES][:, :, :, None, :], (3, K, 6, 6, 4)),
                              np.broadcast_to(nb[:, :, _FACE_SIDES][:, :, None, :, :], (3, K, 6, 6, 4))], axis=4)
    sides_d = np.concatenate([np.broadcast_to(d_a[:, _FACE_SIDES][:, :, None, :], (K, 6, 6, 4)),
                              np.broadcast_to(d_b[:, _FACE_SIDES][:, None, :, :], (K, 6, 6, 4))], axis=3)
    a_side_on_j = np.swapaxes(coincide[:, _FACE_SIDES, :], 2, 3)  # (K, 6 f, 6 j, 4): A side of f ≡ plane j
    b_side_on_f = coincide[:, :, _FACE_SIDES]  # (K, 6 f, 6 j, 4): B side of j ≡ plane f
    active = ~np.concatenate([a_side_on_j, b_side_on_f], axis=3)  # (K, 6, 6, 8)

    def flat(x, lead):  # merge the (6 f, 6 j) axes found after ``lead`` axes into 36 lines
        return x.reshape(x.shape[:lead] + (36,) + x.shape[lead + 2:])

    lo, hi, present = _clip_intervals(flat(start, 2), flat(direction, 2), np.full((K, 36), -np.inf),
                                      np.full((K, 36), np.inf), flat(sides_n, 2), flat(sides_d, 1), flat(active, 1))
    present &= flat(exists, 1)
    term = _segment_term(flat(start, 2), flat(direction, 2), lo, hi, present)
    weight = (np.where(flat(on_a, 1), 1.0, 0.0) * flat(np.broadcast_to(weighted_a[:, :, :, None], (3, K, 6, 6)), 2)
              - np.where(flat(on_b, 1), 1.0, 0.0) * flat(np.broadcast_to(weighted_b[:, :, None, :], (3, K, 6, 6)), 2))
    volume += np.sum(_dot(weight, term), axis=1)
    volume /= 3.0
    return np.clip(volume, 0.0, np.minimum(np.prod(2 * half_a, axis=1), np.prod(2 * half_b, axis=1)))


def _nearest_rotations(R: np.ndarray) -> np.ndarray:
    """(K, 3, 3) nearest rotations (SVD projection) of (K, 3, 3) near-rotations.

    Rotations stored in float32 are orthonormal only to ~1e-7; the polyhedral intersection needs
    the two boxes' frames to be exact inverses of each other, else nearly coincident faces (a perfect
    estimate) are missed.
    """
    U, _, Vt = np.linalg.svd(R)
    flip = np.linalg.det(np.matmul(U, Vt)) < 0
    U[flip, :, -1] *= -1
    return np.matmul(U, Vt)


#: Box pairs per vectorised chunk (keeps temporaries to a few MB; larger chunks are no faster).
_CHUNK = 512


def oriented_box_intersection_volumes(extents_a, R_a, t_a, extents_b, R_b, t_b) -> np.ndarray:
    """Exact volumes (m³) of the intersections of K pairs of oriented boxes.

    Args:
        extents_a, extents_b: (K, 3) full edge lengths, metres (the metric box ``s * size``).
        R_a, R_b: (K, 3, 3) box-to-camera rotations (projected onto SO(3) first: float32 input is
            only orthonormal to ~1e-7).
        t_a, t_b: (K, 3) box centres, metres (camera frame).

    Returns:
        (K,) float64. Disjoint and touching boxes give 0; nested boxes the inner volume.
    """
    half_a = _as_batch(extents_a, (3,)) / 2.0
    half_b = _as_batch(extents_b, (3,)) / 2.0
    R_a, R_b = _as_batch(R_a, (3, 3)), _as_batch(R_b, (3, 3))
    t_a, t_b = _as_batch(t_a, (3,)), _as_batch(t_b, (3,))
    K = max(len(half_a), len(half_b), len(R_a), len(R_b), len(t_a), len(t_b))
    half_a, half_b, t_a, t_b = (np.broadcast_to(x, (K, 3)) for x in (half_a, half_b, t_a, t_b))
    R_a, R_b = (np.broadcast_to(x, (K, 3, 3)) for x in (R_a, R_b))
    out = np.zeros(K)
    # Only pairs whose bounding spheres meet need the polyhedral computation.
    near = np.linalg.norm(t_a - t_b, axis=1) <= np.linalg.norm(half_a, axis=1) + np.linalg.norm(half_b, axis=1)
    idx = np.flatnonzero(near)
    for start in range(0, len(idx), _CHUNK):
        k = idx[start:start + _CHUNK]
        Ra_k, Rb_k = _nearest_rotations(R_a[k]), _nearest_rotations(R_b[k])
        R_ab = np.einsum("kji,kjl->kil", Rb_k, Ra_k)  # R_b^T R_a
        t_ab = np.einsum("kji,kj->ki", Rb_k, t_a[k] - t_b[k])
        out[k] = _intersection_volumes(half_a[k], R_ab, t_ab, half_b[k])
    return out


def oriented_box_ious(extents_a, R_a, t_a, extents_b, R_b, t_b) -> np.ndarray:
    """(K,) exact IoUs in [0, 1] of K pairs of oriented boxes (as :func:`oriented_box_intersection_volumes`)."""
    inter = oriented_box_intersection_volumes(extents_a, R_a, t_a, extents_b, R_b, t_b)
    vol_a = np.prod(_as_batch(extents_a, (3,)), axis=1)
    vol_b = np.prod(_as_batch(extents_b, (3,)), axis=1)
    union = vol_a + vol_b - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where(union > 0.0, inter / union, 0.0)
    return np.clip(iou, 0.0, 1.0)


def oriented_box_intersection_volume(extents_a, R_a, t_a, extents_b, R_b, t_b) -> float:
    """Exact volume (m³) of the intersection of two oriented boxes: extents (3,) m, rotations
    (3, 3) box -> camera, centres (3,) m. See :func:`oriented_box_intersection_volumes`."""
    return float(oriented_box_intersection_volumes(extents_a, R_a, t_a, extents_b, R_b, t_b)[0])


def oriented_box_iou(extents_a, R_a, t_a, extents_b, R_b, t_b) -> float:
    """Exact IoU in [0, 1] of two oriented boxes (arguments as :func:`oriented_box_intersection_volume`)."""
    return float(oriented_box_ious(extents_a, R_a, t_a, extents_b, R_b, t_b)[0])


def symmetry_search_angles(extents: np.ndarray, n_rotations: int = SYMMETRY_ROTATIONS) -> np.ndarray:
    """Angles (radians) about the box's own y axis searched for a y-symmetric object.

    ``k * pi / n_rotations`` for k = 0..n-1 (a box repeats after a half turn). When the x and z
    extents are equal the box repeats after a quarter turn, so only the angles below pi/2 are kept
    (the same set of boxes, half the work). Note: equal x/z extents do *not* make the rotation
    irrelevant — a square cross-section turned by 45° is a different box.
    """
    count = _symmetry_turn_counts(np.asarray(extents, dtype=np.float64).reshape(1, 3), n_rotations)[0]
    return np.arange(count) * (np.pi / n_rotations)


def _symmetry_turn_counts(extents: np.ndarray, n_rotations: int) -> np.ndarray:
    """(N,) how many angles of the half-turn grid :func:`symmetry_search_angles` searches, for (N, 3)
    extents: all ``n_rotations``, or those below a quarter turn when the x and z extents are equal."""
    quarter = int(np.sum(np.arange(n_rotations) * (np.pi / n_rotations) < np.pi / 2 - 1e-12))
    square = np.isclose(extents[:, 0], extents[:, 2], rtol=1e-12, atol=0.0)
    return np.where(square, quarter, n_rotations)


@dataclasses.dataclass(frozen=True)
class BoxArrays:
    """A stack of N poses with sizes (camera frame): what the vectorised IoUs take.

    Attributes:
        scale: (N,) bounding-box diagonals, metres. size: (N, 3) NOCS extents.
        rotation: (N, 3, 3) NOCS -> camera. translation: (N, 3) metres.
    """

    scale: np.ndarray
    size: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray

    @classmethod
    def stack(cls, boxes) -> "BoxArrays":
        """From a sequence of :class:`BoxPose` (e.g. ``InstanceEstimate``, ``InstanceGroundTruth``)."""
        boxes = list(boxes)

        def stacked(name: str, shape: tuple[int, ...]) -> np.ndarray:
            rows = [np.asarray(getattr(b, name), dtype=np.float64).reshape(shape) for b in boxes]
            return np.array(rows).reshape((-1,) + shape)

        return cls(stacked("scale", ()), stacked("size", (3,)), stacked("rotation", (3, 3)),
                   stacked("translation", (3,)))

    @property
    def extents(self) -> np.ndarray:
        """(N, 3) metric box extents ``scale * size``, metres."""
        return self.scale[:, None] * self.size

    def __len__(self) -> int:
        return len(self.scale)

    def take(self, index) -> "BoxArrays":
        return BoxArrays(self.scale[index], self.size[index], self.rotation[index], self.translation[index])


def _as_box_arrays(boxes) -> BoxArrays:
    return boxes if isinstance(boxes, BoxArrays) else BoxArrays.stack(boxes)


def iou_3d_pairs(preds, gts, symmetric_about_y, n_rotations: int = SYMMETRY_ROTATIONS) -> np.ndarray:
    """(N,) exact 3D IoUs of N aligned (prediction, ground truth) pairs of **oriented** metric boxes.

    Args:
        preds, gts: N predictions and N ground truths (:class:`BoxArrays` or sequences of
            :class:`BoxPose`); the metric box is ``scale * size`` posed by (R, t).
        symmetric_about_y: (N,) bool, or one bool for all: the ground truth's symmetry. For a
            symmetric ground truth the IoU is the maximum over turns of the *predicted* box about its
            own y axis (as NOCS ``compute_3d_iou_new``: ``RT_pred @ Ry(theta)``), over the grid of
            :func:`symmetry_search_angles` (k * 5° for the default 36).
        n_rotations: angles in the half-turn grid.

    All pairs (and all their turns) go through one vectorised computation: pass a whole data set.
    """
    p, g = _as_box_arrays(preds), _as_box_arrays(gts)
    if len(p) != len(g):
        raise ValueError(f"iou_3d_pairs needs as many predictions as ground truths, got {len(p)} and {len(g)}")
    out = np.zeros(len(p))
    ext_p, ext_g = p.extents, g.extents
    sym = np.broadcast_to(np.asarray(symmetric_about_y, dtype=bool), (len(p),))
    reach = (np.linalg.norm(ext_p, axis=1) + np.linalg.norm(ext_g, axis=1)) / 2
    near = np.flatnonzero(np.linalg.norm(p.translation - g.translation, axis=1) <= reach)
    if len(near) == 0:
        return out
    # Turns per pair: none (angle 0 only) unless symmetric, else those of symmetry_search_angles.
    n_turns = np.where(sym[near], _symmetry_turn_counts(ext_p[near], n_rotations), 1)
    pair = np.repeat(near, n_turns)
    k = np.arange(len(pair)) - np.repeat(np.cumsum(n_turns) - n_turns, n_turns)  # 0, 1, .. within a pair
    turn = k * (np.pi / n_rotations)
    R_turned = np.matmul(p.rotation[pair], rotation_about_y(turn))
    ious = oriented_box_ious(ext_p[pair], R_turned, p.translation[pair], ext_g[pair], g.rotation[pair],
                             g.translation[pair])
    np.maximum.at(out, pair, ious)
    return out


def _all_pairs(P: int, G: int) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.meshgrid(np.arange(P), np.arange(G), indexing="ij")
    return i.ravel(), j.ravel()


def iou_3d_matrix(preds, gts, symmetric_about_y, n_rotations: int = SYMMETRY_ROTATIONS) -> np.ndarray:
    """(P, G) exact 3D IoUs of every prediction against every ground truth; ``symmetric_about_y``
    is (G,) or one bool. See :func:`iou_3d_pairs`."""
    p, g = _as_box_arrays(preds), _as_box_arrays(gts)
    i, j = _all_pairs(len(p), len(g))
    sym = np.broadcast_to(np.asarray(symmetric_about_y, dtype=bool), (len(g),))
    return iou_3d_pairs(p.take(i), g.take(j), sym[j], n_rotations).reshape(len(p), len(g))


def iou_3d(pred: BoxPose, gt: BoxPose, symmetric_about_y: bool, n_rotations: int = SYMMETRY_ROTATIONS) -> float:
    """Exact 3D IoU in [0, 1] of the predicted and ground-truth **oriented** metric boxes.

    ``pred``/``gt`` have ``rotation`` (3, 3), ``translation`` (3,) m, ``scale`` m and ``size`` (3,)
    NOCS extents. ``symmetric_about_y`` is the ground truth's flag: when set, the maximum over turns
    of the predicted box about its own y axis by k * 180° / ``n_rotations`` (5° steps), as NOCS
    does with 20 full-turn steps. See :func:`iou_3d_pairs`.
    """
    return float(iou_3d_pairs([pred], [gt], bool(symmetric_about_y), n_rotations)[0])


# ---------------------------------------------------------------------------------------------
# Legacy NOCS IoU (for comparison with published tables only)
# ---------------------------------------------------------------------------------------------

def _legacy_nocs_asymmetric_ious(corners_1: np.ndarray, corners_2: np.ndarray) -> np.ndarray:
    """NOCS ``asymmetric_3d_iou`` on (..., 3, 8) corner arrays, bug included; returns (...).

    ``np.amax(bbox, axis=0)`` on a (3, 8) array reduces over x, y, z, giving one number per
    *corner*; the "box" is then the 8-dimensional interval [min_k, max_k] over corners k:
    ``inter = prod(min(max1, max2) - max(min1, min2))`` (0 if any factor < 0),
    ``union = prod(max1 - min1) + prod(max2 - min2) - inter``.
    """
    max_1, min_1 = corners_1.max(axis=-2), corners_1.min(axis=-2)
    max_2, min_2 = corners_2.max(axis=-2), corners_2.min(axis=-2)
    overlap = np.minimum(max_1, max_2) - np.maximum(min_1, min_2)
    inter = np.where(overlap.min(axis=-1) < 0, 0.0, np.prod(overlap, axis=-1))
    union = np.prod(max_1 - min_1, axis=-1) + np.prod(max_2 - min_2, axis=-1) - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        # NOCS would divide by zero (nan) on a zero union; that needs a corner with x = y = z.
        return np.where(union > 0, inter / union, 0.0)


def iou_3d_legacy_nocs_pairs(preds, gts, symmetric_about_y, n_rotations: int = LEGACY_NOCS_ROTATIONS) -> np.ndarray:
    """(N,) LEGACY NOCS 3D IoUs of N aligned pairs; see :func:`iou_3d_legacy_nocs`. Arguments as
    :func:`iou_3d_pairs`."""
    p, g = _as_box_arrays(preds), _as_box_arrays(gts)
    if len(p) != len(g):
        raise ValueError(f"iou_3d_legacy_nocs_pairs needs as many predictions as ground truths, "
                         f"got {len(p)} and {len(g)}")
    sym = np.broadcast_to(np.asarray(symmetric_about_y, dtype=bool), (len(p),))
    turns = rotation_about_y(2 * np.pi * np.arange(n_rotations) / float(n_rotations))  # i = 0 first
    out = np.zeros(len(p))
    for start in range(0, len(p), 4096):
        k = slice(start, start + 4096)
        local_p = NOCS_CORNER_SIGNS[None] * p.size[k, None, :] / 2  # (n, 8, 3): get_3d_bbox(scales)
        local_g = NOCS_CORNER_SIGNS[None] * g.size[k, None, :] / 2
        sR_p = p.scale[k, None, None, None] * np.matmul(p.rotation[k, None], turns[None])  # sRT_pred @ Ry
        corners_p = np.einsum("pnij,pcj->pnic", sR_p, local_p) + p.translation[k, None, :, None]  # (n, T, 3, 8)
        sR_g = g.scale[k, None, None] * g.rotation[k]
        corners_g = np.einsum("pij,pcj->pic", sR_g, local_g) + g.translation[k, :, None]  # (n, 3, 8)
        ious = _legacy_nocs_asymmetric_ious(corners_p, corners_g[:, None])  # (n, T)
        out[k] = np.where(sym[k], np.maximum(0.0, ious.max(axis=1)), ious[:, 0])
    return out


def iou_3d_legacy_nocs_matrix(preds, gts, symmetric_about_y, n_rotations: int = LEGACY_NOCS_ROTATIONS) -> np.ndarray:
    """(P, G) LEGACY NOCS 3D IoUs of every prediction against every ground truth."""
    p, g = _as_box_arrays(preds), _as_box_arrays(gts)
    i, j = _all_pairs(len(p), len(g))
    sym = np.broadcast_to(np.asarray(symmetric_about_y, dtype=bool), (len(g),))
    return iou_3d_legacy_nocs_pairs(p.take(i), g.take(j), sym[j], n_rotations).reshape(len(p), len(g))


def iou_3d_legacy_nocs(pred: BoxPose, gt: BoxPose, symmetric_about_y: bool,
                       n_rotations: int = LEGACY_NOCS_ROTATIONS) -> float:
    """LEGACY NOCS 3D IoU — wrong by design; only for comparison with published tables.

    Reproduces hughw19/NOCS_CVPR2019 ``utils.py`` ``compute_3d_iou_new`` (identical in SPD's
    ``lib/utils.py`` ``compute_3d_IoU``), called there as ``(pred_RT, gt_RT, pred_scales, gt_scales)``:

    - ``get_3d_bbox(scales)`` builds the (3, 8) corners at ``±scales/2`` in NOCS-corner order
      (:data:`NOCS_CORNER_SIGNS`), ``scales`` being the NOCS-frame extents (our ``size``), and
      ``transform_coordinates_3d`` applies the 4x4 ``sRT = [[s R, t], [0, 1]]``: the corners are
      those of our metric box ``s * size``.
    - ``asymmetric_3d_iou`` takes ``np.amax/np.amin(bbox, axis=0)`` — over x, y, z instead of over
      corners — and multiplies the 8 per-corner ranges (:func:`_legacy_nocs_asymmetric_ious`). The
      value depends on the absolute camera-frame position; it is not a box IoU.
    - Symmetric ground truth (bottle, bowl, can; mug with handle not visible): ``max_iou = 0``, then
      for i = 0..n-1, n = 20, ``max_iou = max(max_iou, asym(sRT_pred @ Ry(2 pi i / n), sRT_gt))`` —
      the predicted box turned about its own y axis.
    """
    return float(iou_3d_legacy_nocs_pairs([pred], [gt], bool(symmetric_about_y), n_rotations)[0])


# ---------------------------------------------------------------------------------------------
# Shape
# ---------------------------------------------------------------------------------------------

def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Chamfer distance between two canonical point sets, SPD convention.

    ``mean_i min_j |a_i - b_j|² + mean_j min_i |a_i - b_j|²``: *squared* nearest-neighbour
    distances, averaged within each direction, the two directions summed (SPD ``ChamferLoss``
    with ``nn_distance``, which returns squared distances, and ``backward_weight = 1``).

    Args:
        a: (N, 3) points in the NOCS frame (normalised units: bounding-box diagonal 1).
        b: (M, 3) points in the NOCS frame.

    Returns:
        The distance in squared NOCS-normalised units; shape tables report it × 10³ (i.e. in
        units of 10⁻³).
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    if len(a) == 0 or len(b) == 0:
        raise ValueError(f"chamfer_distance needs non-empty point sets, got {len(a)} and {len(b)} points")
    d_ab, _ = cKDTree(b).query(a)
    d_ba, _ = cKDTree(a).query(b)
    return float(np.mean(d_ab ** 2) + np.mean(d_ba ** 2))
