# configs/network_no_upright_level_lid_angle.yaml (piles: no upright term, levelling, the lid angle),
# and the refinement's winner refined again from its half turns about its NOCS axes, the best kept
# (RefinementConfig.half_turn_restarts). It puts upside-down bowls and bottles right on pile scenes
# (scripts/pose_ambiguity.py) but did not raise grasp success there: 25.6 % against 27.2 % without it
# (seed 1, 40 rounds; docs/grasping.md).
upright_weight: 0.0
level_upright_deg: 15.0
lid_angle: true
refinement_half_turn_restarts: true
