"""Estimators: the contract (``base``) and the baselines ``oracle``, ``centroid``, ``icp``."""
