# The grasp planner before 2026-12-18: every grasp kept whatever its antipodal alignment, and only
# the object frame's 14 fixed approach directions (no world straight-down ring), grasps made from
# the estimated shape alone (no observed points joined). For comparison with the default planner:
# docs/grasping.md.
grasp_set:
  min_antipodal: null
  observed_points: 0
vertical_approach: false
