"""Env observation slots <-> the estimators' SceneObservation."""

from __future__ import annotations

import numpy as np
from envs_fixtures import FakeGraspEnv

from selfsrpe.envs.observation_bridge import (mask_bboxes, observation_from_view, scene_from_observation,
                                              view_from_observation)


def test_valid_slots_round_trip():
    env = FakeGraspEnv(max_instances=4, num_objects=2)
    obs, _ = env.reset(seed=3)
    assert obs["valid"].tolist() == [1, 1, 0, 0]
    scene = scene_from_observation(obs, index=17)
    assert scene.index == 17 and len(scene.views) == 1
    view = scene.views[0]
    assert view.instance_ids.tolist() == [1, 2]
    assert view.categories.tolist() == ["can", "can"]
    assert view.points.shape == (2, env.n0, 3) and view.bbox_2d.shape == (2, 4)
    back = observation_from_view(view, max_instances=4)
    assert back.keys() == obs.keys()
    for key in obs:
        np.testing.assert_array_equal(back[key], obs[key], err_msg=key)
        assert back[key].dtype == obs[key].dtype, key
    assert env.observation_space.contains(back)


def test_bbox_from_mask_and_empty_observation():
    mask = np.zeros((6, 8), np.int32)
    mask[1:4, 2:7] = 5
    mask[5, 0] = 9
    np.testing.assert_array_equal(mask_bboxes(mask, np.array([5, 9, 4])), [[2, 1, 6, 3], [0, 5, 0, 5], [0, 0, 0, 0]])
    obs = observation_from_view(view_from_observation(FakeGraspEnv(num_objects=1).reset(seed=0)[0]), 3)
    obs["valid"][:] = 0
    view = view_from_observation(obs)
    assert len(view.instance_ids) == 0 and view.points.shape[0] == 0 and len(view.categories) == 0
