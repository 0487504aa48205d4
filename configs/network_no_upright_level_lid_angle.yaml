# The shipped network on piles (no upright term), with the levelling of estimates within 15° of
# upright (ModelConfig.level_upright_deg; selfsrpe/registration/level.py) and the laptop lids
# turned to the observed cloud (ModelConfig.lid_angle; docs/grasping.md).
upright_weight: 0.0
level_upright_deg: 15.0
lid_angle: true
