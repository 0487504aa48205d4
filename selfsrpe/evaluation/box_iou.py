"""The exact 3D IoU of oriented boxes, as reported (NOCS's protocol with its bug corrected).

NOCS ``compute_3d_iou_new`` / SPD ``compute_3d_IoU`` compute a wrong IoU (see
``selfsrpe.evaluation.legacy_nocs_iou``). Here the IoU is the exact IoU of the two oriented
boxes (:func:`iou_3d`): the volume of their convex intersection by the divergence theorem over
its clipped boundary segments, vectorised over all pairs of a data set (:func:`iou_3d_pairs`),
with NOCS's symmetric-class search over turns of the prediction about its own y axis on a 5°
grid. Boxes are metric, camera frame (``selfsrpe.evaluation.boxes``).
"""

from __future__ import annotations

import numpy as np

from selfsrpe.evaluation.boxes import BoxPose, all_pairs, as_box_arrays
from selfsrpe.geometry.transforms import rotation_about_y

#: Angles of the symmetric-class search of the correct IoU: the predicted box is turned about its
#: own y axis by k * 180° / n, k = 0..n-1 (5° steps for n = 36). A box is unchanged by a half turn
#: about its own axis, so this half-turn grid equals a 2n-step grid over the full turn.
SYMMETRY_ROTATIONS = 36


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
    touching boxes. With the same outward normal (identical boxes, flush faces) they do not clip
    segments lying on them, lines need two distinct planes, and a face of B on a face plane of A is
    left to A's face (counted once). With opposite outward normals (boxes in face, edge or vertex
    contact) A ∩ B lies in the slab between the two planes, at most that tolerance thick: the
    intersection is flat, has no interior for the segments to bound, and its volume is 0 (at most
    tolerance x face area off, as for the same-normal case), whichever box comes first. (Crediting
    the flat boundary to the faces around it instead gave a volume to touching boxes, and a
    different one with the boxes swapped.)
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
    thin = opposite.any(axis=(1, 2))  # (K,) A ∩ B within a tolerance-thin slab: volume 0
    coincide = same  # (K, 6 of A, 6 of B)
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
    volume = np.where(thin, 0.0, volume / 3.0)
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
    p, g = as_box_arrays(preds), as_box_arrays(gts)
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


def iou_3d_matrix(preds, gts, symmetric_about_y, n_rotations: int = SYMMETRY_ROTATIONS) -> np.ndarray:
    """(P, G) exact 3D IoUs of every prediction against every ground truth; ``symmetric_about_y``
    is (G,) or one bool. See :func:`iou_3d_pairs`."""
    p, g = as_box_arrays(preds), as_box_arrays(gts)
    i, j = all_pairs(len(p), len(g))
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
