# Since 2026-12-25 dense_posed_shape is the default, so this file gives what its name without
# "_dense" gives; it is kept for the runs that name it.
# configs/network_no_upright_level_lid_angle.yaml (piles) with the whole category prior reported as
# the posed shape (NetworkEstimatorConfig.dense_posed_shape; docs/grasping.md).
upright_weight: 0.0
level_upright_deg: 15.0
lid_angle: true
dense_posed_shape: true
