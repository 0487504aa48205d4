"""Grasps that would still hold if the estimate were half a turn off (pose ties on partial views).

On a partial, noisy view the category prior and its half turn about a NOCS axis often fit the
observed points about alike (``scripts/pose_ambiguity.py``: on 20 pile resets, for 40 of the 70
estimates more than 45° off, the truth scored no better than the wrong estimate). No search over
poses resolves such a tie, but a grasp can be chosen that holds under both readings.

For one instance, in its estimate's object frame (NOCS axes, metres: ``p_obj = scale * p_nocs``):

1. ``half_turns``: the shape turned by pi about each NOCS axis through its box centre (the turn
   about y is left out for the y-symmetric categories, where it is the shape itself).
2. ``tied_half_turns``: each turned shape, and the shape itself, is moved by a trimmed,
   translation-only ICP to the instance's observed points (``shift_iterations`` steps,
   ``selfsrpe.registration.lid_angle.fit_turn``: a turned estimate would sit elsewhere, as a
   search from it would put it); a turn ties when its trimmed mean distance from the observed
   points (the ``trim`` share of smallest nearest-neighbour distances, one-sided, so the unseen
   side cannot decide) is at most ``(1 + tolerance)`` times the shape's own: what the camera saw
   does not tell them apart. The moved turn is what the grasps are tested on.
3. ``holds_on``: a grasp holds on a shape when no shape point lies inside the gripper's palm and
   finger boxes at its opening (grown by ``margin``) and at least ``min_points`` lie between the
   pads (``simgen.envs.gripper_geometry``; the same tests as ``grasp_sets`` steps 4-5, on the
   sparse shape).
4. ``flip_failures``: per grasp, the share of the tied turns on which it does not hold (0 when no
   turn ties). ``GraspFeasibility.flip_weight`` takes that share, times the weight, off the
   grasp's ranking score.

Ours, not the paper's; evaluation-time planning only, no ground truth is read.
"""

from __future__ import annotations

import numpy as np

from selfsrpe.envs.grasp_sets import GraspSet, between_pads, gripper_collides
from selfsrpe.registration.lid_angle import fit_turn
from simgen import Y_SYMMETRIC_CATEGORIES
from simgen.envs.gripper_geometry import GripperGeometry

#: The half turns about NOCS x, y and z.
HALF_TURNS = {"x": np.diag([1.0, -1.0, -1.0]), "y": np.diag([-1.0, 1.0, -1.0]), "z": np.diag([-1.0, -1.0, 1.0])}


def half_turns(shape: np.ndarray, category: str) -> dict[str, np.ndarray]:
    """Axis name -> (N, 3) ``shape`` (object frame) turned by pi about that NOCS axis through the
    shape's box centre; without "y" for the y-symmetric categories."""
    shape = np.asarray(shape, np.float64).reshape(-1, 3)
    centre = (shape.max(axis=0) + shape.min(axis=0)) / 2
    return {axis: centre + (shape - centre) @ turn.T for axis, turn in HALF_TURNS.items()
            if not (axis == "y" and category in Y_SYMMETRIC_CATEGORIES)}


def tied_half_turns(shape: np.ndarray, observed: np.ndarray, category: str, tolerance: float,
                    trim: float = 0.9, shift_iterations: int = 6) -> dict[str, np.ndarray]:
    """Axis -> the ``half_turns`` of ``shape`` (N, 3), each moved to ``observed`` (M, 3; both object
    frame, metres), that fit within ``(1 + tolerance)`` of the shape's own trimmed gap (module
    docstring); none without observed points."""
    shape = np.asarray(shape, np.float64).reshape(-1, 3)
    observed = np.asarray(observed, np.float64).reshape(-1, 3)
    if len(observed) == 0 or len(shape) == 0:
        return {}
    own, _ = fit_turn(shape, observed, trim, shift_iterations)
    tied = {}
    for axis, turned in half_turns(shape, category).items():
        cost, shift = fit_turn(turned, observed, trim, shift_iterations)
        if cost <= (1.0 + tolerance) * own + 1e-9:
            tied[axis] = turned + shift
    return tied


def holds_on(shape: np.ndarray, grasps: GraspSet, gripper: GripperGeometry, min_points: int,
             margin: float = 0.0) -> np.ndarray:
    """(G,) bool: which ``grasps`` (grasp -> object poses) hold on ``shape`` (N, 3, object frame,
    metres): no point inside the gripper boxes at the grasp's opening (grown by ``margin``), and
    at least ``min_points`` between the pads."""
    if len(grasps) == 0:
        return np.zeros(0, dtype=bool)
    shape = np.asarray(shape, np.float64).reshape(-1, 3)
    rotations, positions = grasps.poses[:, :3, :3], grasps.poses[:, :3, 3]
    q = np.einsum("nj,gjk->gnk", shape, rotations) - np.einsum("gj,gjk->gk", positions, rotations)[:, None]
    q = q.astype(np.float32)  # (G, N, 3) the shape in each grasp's frame
    collides = gripper_collides(q, grasps.widths, gripper, margin) > 0
    support = between_pads(q, grasps.widths / 2, gripper).sum(axis=1)
    return ~collides & (support >= min_points)


def flip_failures(shape: np.ndarray, observed: np.ndarray, category: str, grasps: GraspSet,
                  gripper: GripperGeometry, tolerance: float, min_points: int, margin: float = 0.0,
                  trim: float = 0.9) -> np.ndarray:
    """(G,) float in [0, 1]: for each of ``grasps``, the share of the tied half turns of ``shape``
    (``tied_half_turns``) on which it does not hold (``holds_on``); 0 everywhere when none ties."""
    tied = tied_half_turns(shape, observed, category, tolerance, trim)
    if not tied or len(grasps) == 0:
        return np.zeros(len(grasps))
    fails = [~holds_on(turned, grasps, gripper, min_points, margin) for turned in tied.values()]
    return np.mean(fails, axis=0)
