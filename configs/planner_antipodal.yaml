# The benchmark's grasp planner, keeping only grasps whose contact patches face the pads squarely
# (selfsrpe.envs.grasp_sets.antipodal_alignment >= 0.7, about 45 degrees: the pads meet no sloped
# face that squeezes the object out or lets it slide). Fewer attempts, fewer slips: docs/grasping.md.
grasp_set:
  min_antipodal: 0.7
