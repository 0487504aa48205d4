"""Estimators by name, as the command line and the grasping environment ask for them."""

from __future__ import annotations

from pathlib import Path

from simgen.dataset.ground_truth_reader import GroundTruthReader

BASELINES = ("oracle", "centroid", "icp")


def make_estimator(name: str, data_dir: str | Path | None = None, seed: int = 0):
    """``oracle`` (needs the dataset's ground truth), ``centroid``, ``icp``, or a Self-SRPE checkpoint
    (a ``.pt`` file from ``selfsrpe.model.checkpoint`` or a run folder holding ``model.pt``)."""
    if name == "oracle":
        if data_dir is None:
            raise ValueError("the oracle estimator needs the dataset folder (it reads ground truth)")
        from selfsrpe.estimators.oracle import OracleEstimator

        return OracleEstimator(GroundTruthReader(data_dir))
    if name == "centroid":
        from selfsrpe.estimators.centroid import CentroidEstimator

        return CentroidEstimator()
    if name == "icp":
        from selfsrpe.estimators.icp import IcpEstimator

        return IcpEstimator(seed=seed)
    path = Path(name)
    if path.exists():
        from selfsrpe.estimators.network import NetworkEstimator

        return NetworkEstimator.from_checkpoint(path, seed=seed)
    raise ValueError(f"unknown estimator {name!r}: accepted {', '.join(BASELINES)}, a Self-SRPE checkpoint (.pt) "
                     "or the folder of a run holding model.pt")
