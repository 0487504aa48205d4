# The shipped network as it reported its posed shape before 2026-12-25: the 256-point subsample of
# the category prior that its pose was fitted to, drawn per view, instead of the whole prior
# (NetworkEstimatorConfig.dense_posed_shape, now true by default). Every network figure measured
# before that date ran so; this file reproduces them (docs/grasping.md).
dense_posed_shape: false
