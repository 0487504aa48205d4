import numpy as np
import pytest

from selfsrpe.geometry.rotation_group import GROUP_ORDER, icosahedral_group, icosahedral_rotations
from selfsrpe.geometry.transforms import rotation_angle


@pytest.fixture(scope="module")
def group():
    return icosahedral_group()


def test_sixty_distinct_proper_rotations(group):
    R = group.rotations
    assert R.shape == (GROUP_ORDER, 3, 3) and R.dtype == np.float64
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0, atol=1e-12)
    diff = np.abs(R[:, None] - R[None]).reshape(GROUP_ORDER, GROUP_ORDER, 9).max(-1)
    assert (diff + np.eye(GROUP_ORDER) > 1e-6).all()


def test_identity_first_and_angle_classes(group):
    assert np.array_equal(group.rotations[0], np.eye(3))
    degrees, counts = np.unique(np.round(np.degrees(group.angles), 6), return_counts=True)
    assert degrees.tolist() == [0.0, 72.0, 120.0, 144.0, 180.0]
    assert counts.tolist() == [1, 12, 20, 12, 15]
    # Order: by rotation angle (non-decreasing).
    assert np.all(np.diff(group.angles) >= -1e-12)


def test_closure_and_cayley_table(group):
    R, table = group.rotations, group.table
    assert table.shape == (GROUP_ORDER, GROUP_ORDER)
    products = R[:, None] @ R[None]
    assert np.abs(products - R[table]).max() < 1e-9
    # Latin square: every row and column is a permutation.
    for k in range(GROUP_ORDER):
        assert sorted(table[k]) == list(range(GROUP_ORDER))
        assert sorted(table[:, k]) == list(range(GROUP_ORDER))
    assert np.array_equal(table[0], np.arange(GROUP_ORDER)) and np.array_equal(table[:, 0], np.arange(GROUP_ORDER))
    # Associativity through the table.
    a, b, c = np.meshgrid(*(np.arange(0, GROUP_ORDER, 7),) * 3, indexing="ij")
    assert np.array_equal(table[table[a, b], c], table[a, table[b, c]])


def test_inverses(group):
    R, inv = group.rotations, group.inverse
    assert np.abs(R[inv] - np.swapaxes(R, 1, 2)).max() < 1e-9
    assert np.all(group.table[np.arange(GROUP_ORDER), inv] == 0)
    assert np.all(group.table[inv, np.arange(GROUP_ORDER)] == 0)


def test_identity_neighbours_are_the_twelve_72_degree_rotations(group):
    nb = group.neighbours
    assert nb.shape == (GROUP_ORDER, 12)
    assert np.allclose(np.degrees(group.angles[nb[0]]), 72.0)
    assert len(set(nb[0].tolist())) == 12 and 0 not in nb[0]


def test_neighbours_are_right_translates_consistent_with_the_table(group):
    R, nb = group.rotations, group.neighbours
    for g in range(GROUP_ORDER):
        assert np.array_equal(nb[g], group.table[g, nb[0]])
        assert np.abs(R[nb[g]] - R[g] @ R[nb[0]]).max() < 1e-9
        # Each is 72 degrees from g, and they are exactly the 12 elements at 72 degrees.
        d = rotation_angle(np.swapaxes(R[g], 0, 1) @ R)
        assert np.allclose(np.degrees(d[nb[g]]), 72.0)
        assert set(np.flatnonzero(np.isclose(np.degrees(d), 72.0)).tolist()) == set(nb[g].tolist())
    assert np.allclose(np.degrees(group.geodesic(np.arange(GROUP_ORDER)[:, None], nb)), 72.0)


def test_larger_neighbourhoods_and_bad_k(group):
    g32 = group.with_neighbours(32)
    assert np.allclose(np.degrees(g32.angles[g32.neighbours[0]]), [72.0] * 12 + [120.0] * 20)
    assert np.array_equal(g32.neighbours[5], g32.table[5, g32.neighbours[0]])
    assert icosahedral_group(32).neighbours.shape == (GROUP_ORDER, 32)
    with pytest.raises(ValueError, match="number of neighbours"):
        icosahedral_group(60)


def test_cached_read_only_and_covering(group):
    assert icosahedral_group() is group
    assert icosahedral_rotations() is group.rotations
    with pytest.raises(ValueError):
        group.rotations[0, 0, 0] = 2.0
    # Every rotation of SO(3) is within 45 degrees of the group (its covering radius is ~44.5°).
    from scipy.spatial.transform import Rotation

    samples = Rotation.random(2000, random_state=0).as_matrix()
    d = rotation_angle(np.einsum("nji,gjk->ngik", samples, group.rotations)).min(axis=1)
    assert np.degrees(d.max()) < 45.0
