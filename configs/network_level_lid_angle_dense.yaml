# Since 2026-12-25 dense_posed_shape is the default, so this file gives what its name without
# "_dense" gives; it is kept for the runs that name it.
# configs/network_level_lid_angle.yaml with the whole category prior (2048 points) reported as the
# posed shape instead of the 256-point subsample the pose was fitted to
# (NetworkEstimatorConfig.dense_posed_shape): what the grasp planner plans on (docs/grasping.md).
level_upright_deg: 15.0
lid_angle: true
dense_posed_shape: true
