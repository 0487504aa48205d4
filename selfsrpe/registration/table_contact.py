"""Table contact: an upright object's box reaches down to the table it stands on.

A partial view sees an upright object's top and its camera-facing side, never the bottom. A fit of
the category prior places the top on the observed top, but the prior's height is the category's,
not the instance's, so the posed prior floats above the table or sinks into it (on the validation
set ``data/val2_tabletop`` the posed prior's lowest point missed the table by a median 0.5-1.2 cm,
while every true box bottom was within 0.3 cm of it). The observation format states where the table
is — the world frame of ``camera_to_world`` has z up and the table top at z = 0
(``simgen.dataset.observation_reader.ViewObservation``) — so the gap is measurable without any
ground truth.

``rest_on_table`` stretches the posed shape along the NOCS axis nearest to the world's up axis so
that its top stays where the fit put it and its bottom touches z = 0: the axis is scaled by
``f = (top - 0) / (top - bottom)`` and the translation moved along world up by ``(top - t_z)(1 - f)``
(``t_z`` the height of the NOCS origin), which keeps the top and puts the bottom on the table (for
a tilted axis a last shift along world up closes what remains of the gap). The
stretched NOCS shape is renormalised to its former bounding-box diagonal and the scale takes the
change, so ``scale * rotation @ shape + translation`` is the stretched posed shape and the box
``scale * size`` its bounding box. Objects tilted more than ``max_tilt_deg`` from upright, or whose
bottom is farther than ``max_gap`` from the table (stacked, or resting on a neighbour), are left as
they are. The rotation is never changed.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from selfsrpe.estimators.base import InstanceEstimate


def upright_axis(rotation: np.ndarray, camera_to_world: np.ndarray) -> tuple[int, float]:
    """The NOCS axis (0, 1 or 2) nearest to the world's up axis and the cosine of its tilt.

    Args:
        rotation: (3, 3) NOCS -> camera rotation; camera_to_world: (4, 4), world z up.
    """
    up_in_nocs = (np.asarray(camera_to_world, np.float64)[:3, :3] @ np.asarray(rotation, np.float64))[2]
    axis = int(np.argmax(np.abs(up_in_nocs)))
    return axis, float(abs(up_in_nocs[axis]))


def table_contact_factor(box_shape: np.ndarray, rotation: np.ndarray, translation: np.ndarray, scale: float,
                         camera_to_world: np.ndarray, max_tilt_deg: float = 25.0, max_gap: float = 0.05,
                         min_height: float = 0.01) -> tuple[int, float, np.ndarray] | None:
    """The stretch that puts a posed shape's bottom on the table (z = 0 in the world), or None.

    Args:
        box_shape: (M, 3) NOCS-frame shape the pose was fitted to (its bounding box is the box).
        rotation (3, 3), translation (3,) metres, scale: the pose, ``p_cam = scale R p + t``.
        camera_to_world: (4, 4); the world has z up and the table top at z = 0.
        max_tilt_deg: largest angle between the nearest NOCS axis and world up.
        max_gap: largest distance (m) between the posed bottom and the table.
        min_height: the posed top must be at least this high (m) above the table.

    Returns:
        (axis, factor, translation): the NOCS axis to scale, its factor, and the new (3,)
        camera-frame translation; None when the object is left as it is.
    """
    c2w = np.asarray(camera_to_world, np.float64)
    R, t = np.asarray(rotation, np.float64), np.asarray(translation, np.float64)
    axis, cos_tilt = upright_axis(R, c2w)
    if cos_tilt < np.cos(np.radians(max_tilt_deg)):
        return None
    up_cam = c2w[2, :3]  # world z axis in the camera frame
    heights = (float(scale) * np.asarray(box_shape, np.float64) @ R.T + t) @ up_cam + c2w[2, 3]
    bottom, top = float(heights.min()), float(heights.max())
    if abs(bottom) > max_gap or top < min_height or top - bottom <= 1e-9:
        return None
    factor = top / (top - bottom)
    origin_height = float(t @ up_cam + c2w[2, 3])
    return axis, factor, t + (top - origin_height) * (1.0 - factor) * up_cam


def stretch_estimate(estimate: InstanceEstimate, stretch: np.ndarray, translation: np.ndarray) -> InstanceEstimate:
    """``estimate`` with its NOCS shapes scaled per axis by ``stretch`` (3,) and the given translation.

    The box shape is ``estimate.posed_shape`` when set, else ``estimate.shape``; both shapes get the
    same stretch and are renormalised to the box shape's former bounding-box diagonal, the scale
    taking the change, so ``scale * rotation @ shape`` is the stretched posed shape (about the NOCS
    origin) and ``scale * size`` its bounding box.
    """
    extent = np.ptp(estimate.box_shape, axis=0).astype(np.float64)
    diagonal, new_diagonal = float(np.linalg.norm(extent)), float(np.linalg.norm(extent * stretch))
    renorm = np.asarray(stretch, np.float64) * (diagonal / new_diagonal)

    def restretch(shape: np.ndarray | None) -> np.ndarray | None:
        return None if shape is None else (np.asarray(shape, np.float64) * renorm).astype(np.float32)

    posed, shape = restretch(estimate.posed_shape), restretch(estimate.shape)
    box = np.ptp(shape if posed is None else posed, axis=0).astype(np.float64)
    return dataclasses.replace(estimate, translation=np.asarray(translation, np.float64),
                               scale=estimate.scale * new_diagonal / diagonal,
                               size=box / max(float(np.linalg.norm(box)), 1e-12), shape=shape, posed_shape=posed)


def rest_on_table(estimate: InstanceEstimate, camera_to_world: np.ndarray, max_tilt_deg: float = 25.0,
                  max_gap: float = 0.05) -> InstanceEstimate:
    """``estimate`` with its box stretched down (or squeezed up) to the table (module docstring).

    The box shape is ``estimate.posed_shape`` when set, else ``estimate.shape``; both shapes get the
    same stretch (``stretch_estimate``). Returns the estimate itself when it is left as it is.
    """
    found = table_contact_factor(estimate.box_shape, estimate.rotation, estimate.translation, estimate.scale,
                                 camera_to_world, max_tilt_deg, max_gap)
    if found is None:
        return estimate
    axis, factor, translation = found
    stretch = np.ones(3)
    stretch[axis] = factor
    out = stretch_estimate(estimate, stretch, translation)
    # a tilted axis stretches a little sideways too: the last of the gap goes along world up
    c2w = np.asarray(camera_to_world, np.float64)
    up_cam = c2w[2, :3]
    bottom = float(((out.scale * out.box_shape.astype(np.float64) @ out.rotation.T + out.translation) @ up_cam).min()
                   + c2w[2, 3])
    return dataclasses.replace(out, translation=out.translation - bottom * up_cam)
