"""Rotation hypotheses of the ICP baseline: multi-start rotations (a farthest-point subset of
the icosahedral group, times turns about y), the discrete look-alikes of box-like shapes, a
prior's approximate self-symmetries, and greedy suppression of near-duplicate hypotheses.
Rotations map the NOCS frame to the camera frame.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from selfsrpe.geometry.rotation_group import icosahedral_group
from selfsrpe.geometry.transforms import rotation_about_y, rotation_angle
from selfsrpe.registration.solver import umeyama
from simgen.assets.library import farthest_point_sample


def start_rotations(num: int, yaw_offsets_deg: tuple[float, ...]) -> np.ndarray:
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


def box_expansions() -> np.ndarray:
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


def distinct_hypotheses(order, R, t, s, count: int, symmetric: bool, angle: float = np.radians(15.0),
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


def near_symmetries(prior: np.ndarray, tree: cKDTree, count: int, symmetric: bool, workers: int,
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
        R, _, mu_s, mu_d = umeyama(np.broadcast_to(S, X.shape), prior[idx.reshape(len(R), -1)],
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
    keep = distinct_hypotheses(order, R_all, t_all, np.ones(len(R_all)), count + 1, symmetric, offset=np.inf)
    keep = keep[keep != 0]
    return R_all[keep], t_all[keep]
