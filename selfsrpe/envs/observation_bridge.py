"""Between the grasping env's observation dict and the estimators' ``SceneObservation``.

The env (``simgen.envs``, see its contract) serves one camera view as fixed-size slots:
``depth`` (H, W) float32 metres, ``instance_mask`` (H, W) int32, ``intrinsics`` (3, 3),
``camera_to_world`` (4, 4), and per slot k < K ``valid`` (K,) int8, ``instance_ids`` (K,) int32,
``categories`` (K,) int64 index into ``simgen.CATEGORIES``, ``points`` / ``normals`` (K, N0, 3)
float32 camera frame (OpenCV, metres) and ``visible_pixels`` (K,) int32. Valid slots come first.
An estimator sees only the valid slots, as the one view of a ``SceneObservation``.
"""

from __future__ import annotations

import numpy as np

from simgen import CATEGORIES
from simgen.dataset.observation_reader import SceneObservation, ViewObservation


def valid_slots(obs: dict) -> np.ndarray:
    """(n,) int indices of the slots of ``obs`` that hold an observed instance."""
    return np.flatnonzero(np.asarray(obs["valid"]).astype(bool))


def mask_bboxes(instance_mask: np.ndarray, instance_ids: np.ndarray) -> np.ndarray:
    """(n, 4) int32 boxes (u_min, v_min, u_max, v_max), inclusive pixels, of each id's mask pixels;
    zeros for an id with no pixel."""
    boxes = np.zeros((len(instance_ids), 4), dtype=np.int32)
    for i, iid in enumerate(instance_ids):
        rows, cols = np.nonzero(instance_mask == iid)
        if len(rows):
            boxes[i] = (cols.min(), rows.min(), cols.max(), rows.max())
    return boxes


def view_from_observation(obs: dict) -> ViewObservation:
    """The env observation ``obs`` as a ``ViewObservation`` holding only the valid slots, in slot
    order; categories become names from ``simgen.CATEGORIES`` and ``bbox_2d`` comes from the mask."""
    slots = valid_slots(obs)
    instance_ids = np.asarray(obs["instance_ids"], dtype=np.int32)[slots]
    mask = np.asarray(obs["instance_mask"], dtype=np.int32)
    category_index = np.asarray(obs["categories"], dtype=np.int64)[slots]
    if np.any((category_index < 0) | (category_index >= len(CATEGORIES))):
        raise ValueError(f"observation 'categories' {category_index.tolist()}: accepted indices "
                         f"0..{len(CATEGORIES) - 1} into simgen.CATEGORIES")
    return ViewObservation(
        depth=np.asarray(obs["depth"], dtype=np.float32),
        intrinsics=np.asarray(obs["intrinsics"], dtype=np.float32),
        camera_to_world=np.asarray(obs["camera_to_world"], dtype=np.float32),
        instance_mask=mask,
        instance_ids=instance_ids,
        categories=np.array([CATEGORIES[c] for c in category_index], dtype=str),
        points=np.asarray(obs["points"], dtype=np.float32)[slots],
        normals=np.asarray(obs["normals"], dtype=np.float32)[slots],
        visible_pixels=np.asarray(obs["visible_pixels"], dtype=np.int32)[slots],
        bbox_2d=mask_bboxes(mask, instance_ids),
    )


def scene_from_observation(obs: dict, index: int) -> SceneObservation:
    """A one-view ``SceneObservation`` of ``obs``; ``index`` keys the estimator's randomness."""
    return SceneObservation(int(index), [view_from_observation(obs)])


def observation_from_view(view: ViewObservation, max_instances: int) -> dict:
    """The env observation dict of ``view`` with ``max_instances`` slots (inverse of
    ``view_from_observation`` up to ``bbox_2d``, which the env does not serve). Tests and
    offline replays build env observations from generated scenes with it."""
    n = len(view.instance_ids)
    if n > max_instances:
        raise ValueError(f"view holds {n} instances; max_instances = {max_instances}")
    n0 = np.asarray(view.points).reshape(n, -1, 3).shape[1] if n else 0
    K = max_instances
    obs = {
        "depth": np.asarray(view.depth, dtype=np.float32),
        "instance_mask": np.asarray(view.instance_mask, dtype=np.int32),
        "intrinsics": np.asarray(view.intrinsics, dtype=np.float32),
        "camera_to_world": np.asarray(view.camera_to_world, dtype=np.float32),
        "valid": np.zeros(K, dtype=np.int8),
        "instance_ids": np.zeros(K, dtype=np.int32),
        "categories": np.zeros(K, dtype=np.int64),
        "points": np.zeros((K, n0, 3), dtype=np.float32),
        "normals": np.zeros((K, n0, 3), dtype=np.float32),
        "visible_pixels": np.zeros(K, dtype=np.int32),
    }
    obs["valid"][:n] = 1
    obs["instance_ids"][:n] = view.instance_ids
    obs["categories"][:n] = [CATEGORIES.index(str(c)) for c in view.categories]
    obs["points"][:n] = view.points
    obs["normals"][:n] = view.normals
    obs["visible_pixels"][:n] = view.visible_pixels
    return obs
