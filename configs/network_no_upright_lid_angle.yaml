# The shipped network on piles (no upright term) with its laptop lids turned to the observed cloud
# (ModelConfig.lid_angle; selfsrpe/registration/lid_angle.py, docs/grasping.md).
upright_weight: 0.0
lid_angle: true
