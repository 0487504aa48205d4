"""Level: an upright object's vertical NOCS axis made exactly vertical.

On the tabletop and packed recipes objects stand on the table, so one NOCS axis of each (y, for
all but a toppled object) points straight up. The network's rotations tilt it: on 27 laptops of
a tabletop validation set (``data/val2_tabletop``, the shipped network) by a median 7.8° in all,
most of it about the hinge axis, where the pose turned toward the lid to split the difference
between the prior's lid angle and the instance's. A 6° tilt lifts the far edge of a 22 cm deep
laptop base 2.3 cm off the table, and moves its lid's top edge, where a grasp closes, as much.

The observation format states where the table is — the world frame of ``camera_to_world`` has z
up (``simgen.dataset.observation_reader.ViewObservation``) — so the tilt is measurable without any
ground truth. ``level_upright`` turns an estimate whose nearest NOCS axis is within
``max_tilt_deg`` of world up by the smallest rotation that makes it exactly vertical, about the
box centre (the NOCS origin: the translation stays). Objects tilted more (toppled, leaning on a
neighbour, lying in a pile) are left as they are.

It is the first of the box steps (``observed_box``). On those 27 laptops, with the lid angle and
the table contact after it, the median rotation error fell from 7.8° to 4.1° and the median p90
distance from the true surface to the posed shape from 3.58 to 3.24 cm; levelled without the lid
angle the lid stays where the tilt had half met it, and the distance grew to 4.43 cm. On the whole
set (30 scenes, 134 objects) with the lid angle, the 5°5cm AP rose from 44.5 to 61.7 and IoU75
from 26.7 to 28.1 (docs/grasping.md). Ours, not the paper's.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from selfsrpe.estimators.base import InstanceEstimate


def levelling_rotation(rotation: np.ndarray, camera_to_world: np.ndarray, max_tilt_deg: float) -> np.ndarray | None:
    """The smallest (3, 3) camera-frame rotation that makes the NOCS axis nearest to world up
    exactly vertical, or None when that axis is tilted more than ``max_tilt_deg`` (or not at all).

    Args:
        rotation: (3, 3) NOCS -> camera rotation; camera_to_world: (4, 4), world z up.
    """
    R, c2w = np.asarray(rotation, np.float64), np.asarray(camera_to_world, np.float64)
    up_cam = c2w[2, :3]  # world z axis in the camera frame
    up_in_nocs = R.T @ up_cam
    axis = int(np.argmax(np.abs(up_in_nocs)))
    if abs(up_in_nocs[axis]) < np.cos(np.radians(max_tilt_deg)):
        return None
    vertical = R[:, axis] * np.sign(up_in_nocs[axis])  # that axis, pointing up, camera frame
    turn = np.cross(vertical, up_cam)
    sine = float(np.linalg.norm(turn))
    if sine < 1e-12:
        return None
    return Rotation.from_rotvec(turn / sine * np.arctan2(sine, float(vertical @ up_cam))).as_matrix()


def level_upright(estimate: InstanceEstimate, camera_to_world: np.ndarray,
                  max_tilt_deg: float = 15.0) -> InstanceEstimate:
    """``estimate`` turned about its box centre so its nearest-to-up NOCS axis is vertical (module
    docstring); the estimate itself when that axis is tilted more than ``max_tilt_deg``."""
    fix = levelling_rotation(estimate.rotation, camera_to_world, max_tilt_deg)
    if fix is None:
        return estimate
    return dataclasses.replace(estimate, rotation=fix @ estimate.rotation)
