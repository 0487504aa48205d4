# The default planner with each instance's observed points joined to its estimated shape
# (GraspSetConfig.observed_points; within observed_max_gap, 2 cm, of it). It helped the shipped
# network on packed scenes and cost the oracle grasps on pile (docs/grasping.md).
grasp_set:
  observed_points: 512
