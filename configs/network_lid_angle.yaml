# The shipped network with its laptop lids turned to the observed cloud (ModelConfig.lid_angle;
# selfsrpe/registration/lid_angle.py, docs/grasping.md).
lid_angle: true
