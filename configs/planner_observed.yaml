# The default planner with each instance's observed points joined to its estimated shape
# (GraspSetConfig.observed_points; within observed_max_gap, 2 cm, of it). It helped the shipped
# network (seed 1: 72.7 % against 70.6 % on packed, 35.4 % against 27.2 % on pile, levelled) and
# cost the oracle (92.7 % against 95.2 %, 79.4 % against 90.5 %; docs/grasping.md). Give it to the
# network alone: scripts/grasp_benchmark.py --planner-for RECIPE CHECKPOINT configs/planner_observed.yaml
grasp_set:
  observed_points: 512
