"""The ICP baseline's registration pieces, one job per module: ``preprocess`` (cloud clean-up),
``hypotheses`` (start rotations, look-alikes, near-duplicate suppression), ``solver`` (similarity
steps and robust weights) and ``visibility`` (which prior points a camera sees). The estimator
that combines them is ``selfsrpe.estimators.icp``."""
