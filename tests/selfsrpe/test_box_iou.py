"""The exact oriented-box IoU (selfsrpe.evaluation.box_iou) against an independent polytope
computation, on random, touching, nested, coplanar and disjoint boxes, in both argument orders."""

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection
from scipy.spatial.transform import Rotation

from selfsrpe.evaluation import box_iou
from selfsrpe.evaluation.box_iou import (iou_3d, iou_3d_matrix, iou_3d_pairs, oriented_box_intersection_volume,
                                         oriented_box_intersection_volumes, oriented_box_iou, oriented_box_ious,
                                         symmetry_search_angles)
from types import SimpleNamespace

# A division by zero that escapes its errstate (a parallel edge and plane, an empty union) is a fault.
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

I = np.eye(3)


def halfspaces(extents, R, t):
    """(6, 4) rows [n, -d] of the box's faces n . p <= d (scipy's A x + b <= 0 form)."""
    rows = []
    for k in range(3):
        n = R[:, k]
        rows += [np.r_[n, -(n @ t) - extents[k] / 2], np.r_[-n, n @ t - extents[k] / 2]]
    return np.array(rows)


def reference_volume(ea, Ra, ta, eb, Rb, tb):
    """Volume of A ∩ B by scipy: the Chebyshev centre (linprog) as interior point, the vertices by
    HalfspaceIntersection, the volume by ConvexHull. No interior (inscribed radius below 1e-9 of the
    boxes' size: disjoint, touching or flat) is volume 0."""
    ea, eb, ta, tb = (np.asarray(x, float) for x in (ea, eb, ta, tb))
    H = np.vstack([halfspaces(ea, Ra, ta), halfspaces(eb, Rb, tb)])
    A, b = H[:, :3], -H[:, 3]
    size = max(ea.max(), eb.max())
    lp = linprog(np.r_[0, 0, 0, -1], A_ub=np.c_[A, np.linalg.norm(A, axis=1)], b_ub=b,
                 bounds=[(None, None)] * 3 + [(0, size)], method="highs")
    if lp.status != 0 or lp.x[3] <= 1e-9 * size:
        return 0.0
    return ConvexHull(HalfspaceIntersection(H, lp.x[:3]).intersections).volume


def both_orders(ea, Ra, ta, eb, Rb, tb):
    """(V(A, B), V(B, A)) for batches."""
    return (oriented_box_intersection_volumes(ea, Ra, ta, eb, Rb, tb),
            oriented_box_intersection_volumes(eb, Rb, tb, ea, Ra, ta))


def random_pairs(seed, K, spread=0.06):
    rng = np.random.default_rng(seed)
    ea, eb = rng.uniform(0.02, 0.3, (K, 3)), rng.uniform(0.02, 0.3, (K, 3))
    Ra, Rb = Rotation.random(K, random_state=seed + 1).as_matrix(), Rotation.random(K, random_state=seed + 2).as_matrix()
    ta, tb = rng.normal(0, spread, (K, 3)), rng.normal(0, spread, (K, 3))
    return ea, Ra, ta, eb, Rb, tb


# ------------------------------------------------------------------------ the face-contact fault (issue 9)

def test_face_contact_of_unequal_boxes_is_zero_in_either_order():
    # Issue 9: A's +x face on B's -x face (opposite normals) was credited 0.01887, the swap 0.0.
    assert oriented_box_iou([1, 1, 1], I, [0, 0, 0], [.5, .5, .5], I, [.75, 0, 0]) == 0.0
    assert oriented_box_iou([.5, .5, .5], I, [.75, 0, 0], [1, 1, 1], I, [0, 0, 0]) == 0.0


@pytest.mark.parametrize("delta", [-1e-3, -1e-7, -1e-9, -1e-12, 0.0, 1e-12, 1e-9, 1e-8, 1e-7, 1e-5, 1e-3])
def test_near_face_contact_volume_is_the_overlap_slab(delta):
    # B overlaps A by delta along x (a gap for delta < 0): the volume is 0.25 * max(delta, 0),
    # continuous through contact (a 1e-9 gap or overlap was credited 0.0208), in either order.
    true = 0.25 * max(delta, 0.0)
    va, vb = both_orders([1, 1, 1], I, [0, 0, 0], [.5, .5, .5], I, [.75 - delta, 0, 0])
    assert va[0] == pytest.approx(true, abs=2e-9)
    assert vb[0] == pytest.approx(true, abs=2e-9)
    # The same in a random common pose.
    R, t = Rotation.random(random_state=3).as_matrix(), np.array([0.1, -0.2, 0.7])
    va, vb = both_orders([1, 1, 1], R, t, [.5, .5, .5], R, t + R @ [.75 - delta, 0, 0])
    assert va[0] == pytest.approx(true, abs=2e-9)
    assert vb[0] == pytest.approx(true, abs=2e-9)


# ------------------------------------------------------------------------ agreement with the reference

def test_random_boxes_agree_with_the_polytope_reference_and_are_symmetric():
    K = 300
    ea, Ra, ta, eb, Rb, tb = random_pairs(21, K)
    va, vb = both_orders(ea, Ra, ta, eb, Rb, tb)
    reference = np.array([reference_volume(ea[k], Ra[k], ta[k], eb[k], Rb[k], tb[k]) for k in range(K)])
    np.testing.assert_allclose(va, reference, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(vb, va, rtol=1e-12, atol=1e-15)
    assert 0.3 * K < (reference > 0).sum() < K  # both overlapping and disjoint pairs were drawn
    ia = oriented_box_ious(ea, Ra, ta, eb, Rb, tb)
    np.testing.assert_allclose(oriented_box_ious(eb, Rb, tb, ea, Ra, ta), ia, rtol=0, atol=1e-12)


def test_boxes_sharing_an_axis_or_an_orientation_agree_with_the_reference():
    # Shared y axis (a symmetric-class turn) and equal orientations: many parallel face planes.
    K = 120
    ea, Ra, ta, eb, Rb, tb = random_pairs(31, K)
    turn = Rotation.from_rotvec(np.outer(np.random.default_rng(32).uniform(0, np.pi, K), [0, 1, 0])).as_matrix()
    Rb[:60] = Ra[:60] @ turn[:60]
    Rb[60:] = Ra[60:]
    va, vb = both_orders(ea, Ra, ta, eb, Rb, tb)
    reference = np.array([reference_volume(ea[k], Ra[k], ta[k], eb[k], Rb[k], tb[k]) for k in range(K)])
    np.testing.assert_allclose(va, reference, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(vb, va, rtol=1e-12, atol=1e-15)


def _posed(rng, offsets, ea, eb):
    """A at a random pose, B at A's orientation and offset (in A's frame) by each row of offsets."""
    K = len(offsets)
    R = Rotation.random(K, random_state=int(rng.integers(1 << 30))).as_matrix()
    ta = rng.normal(0, 0.3, (K, 3))
    tb = ta + np.einsum("kij,kj->ki", R, offsets)
    return ea, R, ta, eb, R, tb


def test_coplanar_faces_with_the_same_normals_give_the_product_of_overlaps():
    # B offset from A along some axes so that 1, 2 or 3 pairs of faces are flush (coplanar, same
    # outward normal): the intersection is the product of the interval overlaps.
    rng = np.random.default_rng(41)
    ea = np.tile([0.2, 0.3, 0.4], (6, 1))
    eb = np.array([[0.1, 0.3, 0.4], [0.1, 0.1, 0.4], [0.1, 0.1, 0.1], [0.2, 0.3, 0.2], [0.4, 0.3, 0.4],
                   [0.2, 0.3, 0.4]])
    offsets = (ea - eb) / 2  # B flush with A's + faces
    offsets[4, 0] = 0.05  # B sticks out of A's +x face by 0.15, flush in y and z
    offsets[5] = [0.1, 0, 0]  # equal boxes shifted by half a side along x
    true = np.prod(np.minimum(ea / 2, offsets + eb / 2) - np.maximum(-ea / 2, offsets - eb / 2), axis=1)
    case = _posed(rng, offsets, ea, eb)
    va, vb = both_orders(*case)
    np.testing.assert_allclose(va, true, rtol=1e-9)
    np.testing.assert_allclose(vb, true, rtol=1e-9)
    reference = [reference_volume(*(x[k] for x in case)) for k in range(len(true))]
    np.testing.assert_allclose(va, reference, rtol=1e-9)


def test_touching_boxes_have_zero_volume_in_either_order():
    rng = np.random.default_rng(51)
    ea = np.tile([0.2, 0.3, 0.4], (6, 1))
    eb = np.array([[0.1, 0.1, 0.1], [0.3, 0.5, 0.1], [0.1, 0.1, 0.1], [0.05, 0.6, 0.2], [0.1, 0.1, 0.1],
                   [0.2, 0.3, 0.4]])
    h = (ea + eb) / 2
    offsets = np.array([[h[0, 0], 0.02, -0.03],       # face contact, B's face inside A's
                        [h[1, 0], 0.0, 0.0],          # face contact, B's face larger than A's
                        [h[2, 0], h[2, 1], 0.01],     # edge contact
                        [h[3, 0], h[3, 1], 0.0],      # edge contact, B's edge longer than A's
                        [h[4, 0], h[4, 1], h[4, 2]],  # vertex contact
                        [0.0, 0.0, h[5, 2]]])         # equal boxes, face to face
    case = _posed(rng, offsets, ea, eb)
    va, vb = both_orders(*case)
    assert np.all(va <= 1e-12) and np.all(vb <= 1e-12), (va, vb)
    assert np.all(oriented_box_ious(*case) <= 1e-12)


def test_turned_boxes_touching_by_an_edge_or_a_vertex_have_zero_volume():
    # Not parallel, so no coincident planes: B turned 45° about z touches A's +x face by an edge;
    # B turned to stand on a corner touches A's +x face by a vertex.
    a = ([0.2, 0.2, 0.2], I, [0, 0, 0])
    edge_R = Rotation.from_euler("z", 45, degrees=True).as_matrix()
    edge = ([0.1, 0.1, 0.1], edge_R, [0.1 + 0.05 * np.sqrt(2), 0.0, 0.0])
    corner_R = Rotation.align_vectors([[-1, 0, 0]], [[-1, -1, -1]])[0].as_matrix()  # corner (-,-,-) -> -x
    corner = ([0.1, 0.1, 0.1], corner_R, [0.1 + 0.05 * np.sqrt(3), 0.01, -0.02])
    for b in (edge, corner):
        for first, second in ((a, b), (b, a)):
            assert oriented_box_intersection_volumes(*first, *second)[0] == pytest.approx(0.0, abs=1e-15)
        # Pushed in by 1e-3: a small wedge or pyramid, as the reference has it.
        pushed = (b[0], b[1], np.subtract(b[2], [1e-3, 0, 0]))
        ref = reference_volume(*a, *pushed)
        assert ref > 0
        va, vb = both_orders(*a, *pushed)
        assert va[0] == pytest.approx(ref, rel=1e-9) and vb[0] == pytest.approx(ref, rel=1e-9)


def test_a_vertex_poking_into_a_face_gives_a_tiny_non_negative_volume():
    # A turned box's lowest corner 1e-12 .. 1e-6 deep into A's +x face: the divergence-theorem sum
    # cancels to rounding, which must not come out negative.
    rng = np.random.default_rng(65)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    for i in range(100):
        R = Rotation.random(random_state=1000 + i).as_matrix()
        e = rng.uniform(0.05, 0.2, 3)
        corners = signs * e / 2 @ R.T
        depth = 10.0 ** rng.uniform(-12, -6)
        t = np.array([0.1, 0.01, -0.02]) - corners[np.argmin(corners[:, 0])] - [depth, 0, 0]
        for v in both_orders([0.2, 0.2, 0.2], I, [0, 0, 0], e, R, t):
            assert 0.0 <= v[0] <= depth * 0.04


def test_nested_boxes_give_the_inner_volume_in_either_order():
    rng = np.random.default_rng(61)
    K = 40
    outer = rng.uniform(0.2, 0.4, (K, 3))
    Ro = Rotation.random(K, random_state=62).as_matrix()
    Ri = Rotation.random(K, random_state=63).as_matrix()
    inner = rng.uniform(0.2, 1.0, (K, 3)) * outer.min(axis=1, keepdims=True) / np.sqrt(3) * 0.9
    to = rng.normal(0, 0.2, (K, 3))
    # The inner box's circumsphere fits in the outer box's inscribed sphere with room to move.
    room = outer.min(axis=1) / 2 - np.linalg.norm(inner, axis=1) / 2
    ti = to + rng.normal(0, 1, (K, 3)) / np.sqrt(3) * room[:, None] * 0.3
    va, vb = both_orders(inner, Ri, ti, outer, Ro, to)
    np.testing.assert_allclose(va, np.prod(inner, axis=1), rtol=1e-12)
    np.testing.assert_allclose(vb, np.prod(inner, axis=1), rtol=1e-12)
    assert np.all(va <= np.prod(inner, axis=1)) and np.all(vb <= np.prod(inner, axis=1))  # not one rounding over
    # Nested with one shared face plane (inner flush with the outer's +y face, same orientation).
    ea, eb = np.array([0.3, 0.3, 0.3]), np.array([0.1, 0.2, 0.1])
    case = (ea, Ro[0], to[0], eb, Ro[0], to[0] + Ro[0] @ [0.02, 0.05, -0.01])
    for first, second in ((case[:3], case[3:]), (case[3:], case[:3])):
        assert oriented_box_intersection_volumes(*first, *second)[0] == pytest.approx(np.prod(eb), rel=1e-12)


def test_disjoint_boxes_have_zero_volume():
    # Bounding spheres overlap (so the polyhedral computation runs) but a separating plane exists.
    K = 200
    ea, Ra, ta, eb, Rb, tb = random_pairs(71, K, spread=0.12)
    reference = np.array([reference_volume(ea[k], Ra[k], ta[k], eb[k], Rb[k], tb[k]) for k in range(K)])
    disjoint = reference == 0
    near = np.linalg.norm(ta - tb, axis=1) <= (np.linalg.norm(ea, axis=1) + np.linalg.norm(eb, axis=1)) / 2
    assert (disjoint & near).sum() >= 20
    va, vb = both_orders(ea, Ra, ta, eb, Rb, tb)
    assert np.all(va[disjoint] == 0.0) and np.all(vb[disjoint] == 0.0)
    np.testing.assert_allclose(va, reference, rtol=1e-9, atol=1e-13)
    # Far apart: the bounding-sphere shortcut.
    assert oriented_box_iou([1, 1, 1], I, [0, 0, 0], [1, 1, 1], I, [5, 0, 0]) == 0.0


def test_iou_is_volume_over_union():
    ea, Ra, ta, eb, Rb, tb = random_pairs(81, 50)
    v = oriented_box_intersection_volumes(ea, Ra, ta, eb, Rb, tb)
    union = np.prod(ea, axis=1) + np.prod(eb, axis=1) - v
    np.testing.assert_allclose(oriented_box_ious(ea, Ra, ta, eb, Rb, tb), v / union, rtol=1e-12)
    assert oriented_box_iou(ea[0], Ra[0], ta[0], ea[0], Ra[0], ta[0]) == pytest.approx(1.0, abs=1e-12)


def test_perturbed_contacts_stay_within_the_tolerance_slab():
    # Face, edge and vertex contact with the second box turned and moved by eps (1e-16 .. 1e-9):
    # the intersection is at most an eps-thin slab, in either order. Without the opposite-face
    # rule these came out as large as the boxes themselves.
    rng = np.random.default_rng(91)
    K = 300
    ea, eb = rng.uniform(0.05, 0.3, (K, 3)), rng.uniform(0.05, 0.3, (K, 3))
    R = Rotation.random(K, random_state=92).as_matrix()
    ta = rng.normal(0, 0.3, (K, 3))
    offsets = rng.uniform(-0.9, 0.9, (K, 3)) * (ea + eb) / 2
    for k in range(K):
        for j, axis in enumerate(rng.permutation(3)[:1 + k % 3]):  # 1, 2 or 3 contact axes
            offsets[k, axis] = rng.choice([-1, 1]) * (ea[k, axis] + eb[k, axis]) / 2
    eps = 10.0 ** rng.uniform(-16, -9, K)
    Rb = Rotation.from_rotvec(rng.normal(size=(K, 3)) * eps[:, None]).as_matrix() @ R
    tb = ta + np.einsum("kij,kj->ki", R, offsets) + rng.normal(size=(K, 3)) * eps[:, None]
    area = np.maximum(ea.max(axis=1), eb.max(axis=1)) ** 2
    for v in both_orders(ea, R, ta, eb, Rb, tb):
        assert np.all(v >= 0.0)
        assert np.all(v <= area * eps), (v / (area * eps)).max()


def test_tolerance_is_per_pair_in_a_batch():
    # A 1e-7 overlap of unit boxes is a volume, even beside a pair of 100 m boxes (whose coincidence
    # tolerance is 5e-7) in the same call.
    # A pair in face contact (volume 0) in the same call leaves the others alone.
    ea = np.array([[1.0, 1, 1], [100.0, 100, 100], [1.0, 1, 1]])
    eb = np.array([[0.5, 0.5, 0.5], [100.0, 100, 100], [0.5, 0.5, 0.5]])
    tb = np.array([[0.75 - 1e-7, 0, 0], [10.0, 0, 0], [0.75, 0, 0]])
    for v in both_orders(ea, np.stack([I, I, I]), np.zeros((3, 3)), eb, np.stack([I, I, I]), tb):
        assert v[0] == pytest.approx(0.25e-7, rel=1e-3)
        assert v[1] == pytest.approx(90 * 100 * 100, rel=1e-12)
        assert v[2] == 0.0


def test_flush_faces_of_differently_indexed_planes_agree_with_the_reference():
    # B turned by 90° about A's z (and about x) relative to A, so that A's face i lies on B's face
    # j != i: the coincidence tables must not be read as if they were symmetric.
    rng = np.random.default_rng(93)
    ea = np.array([0.2, 0.3, 0.4])
    for turn, eb in ((Rotation.from_euler("z", 90, degrees=True), np.array([0.3, 0.1, 0.4])),
                     (Rotation.from_euler("x", 90, degrees=True), np.array([0.1, 0.4, 0.2])),
                     (Rotation.from_euler("zx", [90, 90], degrees=True), np.array([0.3, 0.4, 0.1]))):
        Rt = turn.as_matrix()
        ext_b_in_a = np.abs(Rt) @ eb  # B's extents along A's axes
        for k in range(8):
            offset = (ea - ext_b_in_a) / 2 * rng.choice([-1, 1], 3)  # flush with A's faces
            offset[k % 3] += rng.uniform(0, 0.05) * (k % 2)  # sticking out along one axis
            R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
            ta = rng.normal(0, 0.3, 3)
            case = (ea, R, ta, eb, R @ Rt, ta + R @ offset)
            ref = reference_volume(*case)
            assert ref > 0
            va, vb = both_orders(*case)
            assert va[0] == pytest.approx(ref, rel=1e-9) and vb[0] == pytest.approx(ref, rel=1e-9)


def test_identical_and_nested_boxes_never_exceed_the_smaller_volume():
    ea, Ra, ta, _, _, _ = random_pairs(94, 300)
    for v in both_orders(ea, Ra, ta, ea, Ra, ta):
        assert np.all(v <= np.prod(ea, axis=1))
        np.testing.assert_allclose(v, np.prod(ea, axis=1), rtol=1e-12)
    iou = oriented_box_ious(ea, Ra, ta, ea, Ra, ta)
    assert np.all(iou <= 1.0)
    np.testing.assert_allclose(iou, 1.0, rtol=1e-12)


def test_empty_boxes_have_iou_zero():
    assert oriented_box_iou([0, 0, 0], I, [0, 0, 0], [0, 0, 0], I, [0, 0, 0]) == 0.0
    assert oriented_box_iou([0, 1, 1], I, [0, 0, 0], [1, 1, 1], I, [0, 0, 0]) == 0.0


def test_any_one_argument_may_carry_the_batch():
    ea, Ra, ta, eb, Rb, tb = random_pairs(95, 5)
    full = oriented_box_intersection_volumes(ea, Ra, ta, eb, Rb, tb)
    args = [ea, Ra, ta, eb, Rb, tb]
    for i in range(6):
        single = [a[0] for a in args]
        single[i] = args[i]
        assert len(oriented_box_intersection_volumes(*single)) == 5
    lone = [a[0] for a in args]
    assert oriented_box_intersection_volume(*lone) == full[0]
    assert isinstance(oriented_box_intersection_volume(*lone), float)


def test_nearest_rotations_are_proper_rotations():
    rng = np.random.default_rng(96)
    M = rng.normal(size=(50, 3, 3))
    M[:25] = Rotation.random(25, random_state=97).as_matrix() @ np.diag([1.0, 1.0, -1.0])  # reflections
    R = box_iou._nearest_rotations(M.copy())
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(I, (50, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    # The nearest one (Frobenius), as scipy's Kabsch solution has it: align M's columns to the axes.
    for m in M[25:]:  # generic: about half of them improper (det < 0)
        np.testing.assert_allclose(box_iou._nearest_rotations(m[None].copy())[0],
                                   Rotation.align_vectors(m.T, I)[0].as_matrix(), atol=1e-9)
    Q = Rotation.random(10, random_state=98).as_matrix()
    np.testing.assert_allclose(box_iou._nearest_rotations(Q.astype(np.float32).astype(np.float64)), Q, atol=1e-6)


def test_face_and_edge_tables_describe_the_cube():
    quad, sides, edge_side = box_iou._face_tables()
    edges = box_iou._edge_tables()
    np.testing.assert_array_equal(quad, box_iou._FACE_QUAD)
    np.testing.assert_array_equal(sides, box_iou._FACE_SIDES)
    np.testing.assert_array_equal(edge_side, box_iou._EDGE_SIDE)
    np.testing.assert_array_equal(edges, box_iou._EDGES)

    def normal(plane):
        n = np.zeros(3)
        n[plane % 3] = 1.0 if plane < 3 else -1.0
        return n

    def corners(f):  # face f's corners on the cube [-1, 1]^3
        k = f % 3
        a, b = (k + 1) % 3, (k + 2) % 3
        out = np.tile(normal(f), (4, 1))
        out[:, a], out[:, b] = quad[f, :, 0], quad[f, :, 1]
        return out

    for f in range(6):
        c = corners(f)
        assert len({tuple(p) for p in c}) == 4 and np.all(np.abs(c) == 1)
        for e in range(4):  # counter-clockwise about the outward normal
            assert np.cross(c[(e + 1) % 4] - c[e], c[(e + 2) % 4] - c[(e + 1) % 4]) @ normal(f) > 0
            side = edge_side[f, e]  # the plane through corners e and e+1
            for p in (c[e], c[(e + 1) % 4]):
                assert p @ normal(side) == 1.0
        assert set(sides[f]) == {p for p in range(6) if p % 3 != f % 3}
    assert edges.shape == (12, 3)
    assert len({frozenset(e[:2]) for e in edges}) == 12
    for left, right, e in edges:
        c = corners(left)
        assert c[e] @ normal(right) == 1.0 and c[(e + 1) % 4] @ normal(right) == 1.0


def test_symmetry_search_angles():
    step = np.pi / 36
    np.testing.assert_allclose(symmetry_search_angles(np.array([1.0, 2.0, 3.0])), np.arange(36) * step)
    np.testing.assert_allclose(symmetry_search_angles(np.array([1.0, 2.0, 1.0])), np.arange(18) * step)
    np.testing.assert_allclose(symmetry_search_angles(np.array([1.0, 2.0, 1.0]), 4), [0.0, np.pi / 4])
    assert len(symmetry_search_angles(np.array([1.0, 2.0, 2.0]))) == 36  # y and z equal: no shortcut
    assert len(symmetry_search_angles(np.array([1.0, 2.0, 1.000001]))) == 36  # nearly square is not square
    assert len(symmetry_search_angles(np.array([1e-9, 1.0, 3e-9]))) == 36  # no absolute tolerance


def _box(R=I, t=(0.0, 0.0, 1.0), extents=(1.0, 2.0, 3.0)):
    extents = np.asarray(extents, float)
    s = float(np.linalg.norm(extents))
    return SimpleNamespace(rotation=np.asarray(R, float), translation=np.asarray(t, float), scale=s, size=extents / s)


def test_symmetric_search_uses_the_given_grid():
    # Turned 30° about y: on the 5° grid (n = 36), not on the 45° grid (n = 4).
    g, p = _box(), _box(Rotation.from_euler("y", 30, degrees=True).as_matrix())
    assert iou_3d(p, g, True) == pytest.approx(1.0, abs=1e-12)
    assert iou_3d(p, g, True, 4) < 0.9
    assert iou_3d_matrix([p], [g], True, 4)[0, 0] == pytest.approx(iou_3d(p, g, True, 4), abs=1e-12)
    assert iou_3d_pairs([p], [g], [True], 4)[0] == pytest.approx(iou_3d(p, g, True, 4), abs=1e-12)


def test_elongated_boxes_far_apart_along_their_length_still_overlap():
    # Centres 0.9 apart, each box 1 long: overlap 0.1 along x (the bounding-sphere shortcut must
    # use the half diagonals).
    g, p = _box(extents=(1.0, 0.01, 0.01)), _box(t=(0.9, 0.0, 1.0), extents=(1.0, 0.01, 0.01))
    assert iou_3d(p, g, False) == pytest.approx(0.1 / 1.9, rel=1e-9)
    assert iou_3d_matrix([p], [g], False)[0, 0] == pytest.approx(0.1 / 1.9, rel=1e-9)


def test_pairs_need_as_many_predictions_as_ground_truths():
    with pytest.raises(ValueError, match="as many predictions as ground truths, got 2 and 1"):
        iou_3d_pairs([_box(), _box()], [_box()], False)
