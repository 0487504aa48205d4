# configs/network_no_upright_level_lid_angle.yaml (piles: no upright term, levelling, the lid angle),
# and the refinement's winner refined again from its half turns about its NOCS axes, the best kept
# (RefinementConfig.half_turn_restarts): on pile scenes the network's estimate was often the
# upside-down flip of a bowl or a bottle that the refined truth outscored (scripts/pose_ambiguity.py).
upright_weight: 0.0
level_upright_deg: 15.0
lid_angle: true
refinement_half_turn_restarts: true
