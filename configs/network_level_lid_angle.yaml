# The shipped network on scenes of standing objects (tabletop, packed): each estimate within 15° of
# upright made exactly upright (ModelConfig.level_upright_deg; selfsrpe/registration/level.py),
# then the laptop lids turned to the observed cloud (ModelConfig.lid_angle). The levelling takes
# away the tilt the pose used to meet the lid halfway, so it goes with the lid angle (docs/grasping.md).
level_upright_deg: 15.0
lid_angle: true
