# The default planner, with the half-turn ties of the estimate weighed in the ranking
# (selfsrpe.envs.flip_robustness; GraspFeasibility.flip_weight): a grasp that would not hold if
# the instance were half a turn off, where the observed points fit that turn within 10 % of the
# estimate, loses up to 1.0 of its score. Meant for an estimator whose wrong poses are ties of its
# own score, as the network's on piles are (docs/grasping.md).
feasibility:
  flip_weight: 1.0
  flip_tie_tolerance: 0.1
