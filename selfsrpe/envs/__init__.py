"""The estimator side of the grasping environment (``simgen.envs``): observations to estimates,
estimates to grasp sets, grasp sets to feasible world actions, and policies over them."""

from selfsrpe.envs.action_adapter import (GraspActionAdapter, GraspFeasibility, WorldActionCodec, action_to_pose,
                                          object_to_world, pose_to_action, scene_cloud)
from selfsrpe.envs.estimator_wrapper import (DEFAULT_SHAPE_POINTS, EstimatorWrapper, estimate_space, resample_shape,
                                             resolve_estimator, scene_index)
from selfsrpe.envs.grasp_sets import GraspSet, GraspSetConfig, make_grasp_set
from selfsrpe.envs.observation_bridge import (mask_bboxes, observation_from_view, scene_from_observation,
                                              view_from_observation)
from selfsrpe.envs.oracle import EnvOracleEstimator, MissingGroundTruthError
from selfsrpe.envs.policy import BestGraspPolicy, GraspChoice, centroid_topdown_action, centroid_topdown_pose

__all__ = [
    "BestGraspPolicy", "DEFAULT_SHAPE_POINTS", "EnvOracleEstimator", "EstimatorWrapper", "GraspActionAdapter",
    "GraspChoice", "GraspFeasibility", "GraspSet", "GraspSetConfig", "MissingGroundTruthError", "WorldActionCodec",
    "action_to_pose", "centroid_topdown_action", "centroid_topdown_pose", "estimate_space", "make_grasp_set",
    "mask_bboxes", "object_to_world", "observation_from_view", "pose_to_action", "resample_shape",
    "resolve_estimator", "scene_cloud", "scene_from_observation", "scene_index", "view_from_observation",
]
