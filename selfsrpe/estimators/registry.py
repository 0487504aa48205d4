"""Estimators by name, as the command line and the grasping environment ask for them."""

from __future__ import annotations

from pathlib import Path

BASELINES = ("oracle", "centroid", "icp")


#: Estimators whose settings ``config`` (a YAML file) may give.
CONFIGURABLE = ("icp",)


def make_estimator(name: str, data_dir: str | Path | None = None, seed: int | None = None,
                   config: str | Path | None = None, data_format: str | None = None):
    """``oracle`` (needs the dataset's ground truth), ``centroid``, ``icp``, or a Self-SRPE checkpoint
    (a ``.pt`` file from ``selfsrpe.model.checkpoint`` or a run folder holding ``model.pt``).

    ``config``: a YAML file of settings, for ``icp`` an ``IcpConfig``, for a checkpoint a
    ``NetworkEstimatorConfig`` (sampler, upright_weight, shape_weight, refinement settings,
    pose_shape, polish_iterations, seed) (any subset of the fields; unknown keys are errors naming the file and the
    key). ``seed``, when given, overrides the configuration's seed (default 0). ``data_format``
    (oracle only): the dataset's layout, native, nocs or bop (``simgen.dataset.formats``; detected
    when None).
    """
    path = Path(name)
    if config is not None and name not in CONFIGURABLE and not path.exists():
        raise ValueError(f"--estimator-config: estimator {name!r} takes no configuration file; "
                         f"accepted for {', '.join(CONFIGURABLE)} and checkpoints")
    if name == "oracle":
        if data_dir is None:
            raise ValueError("the oracle estimator needs the dataset folder (it reads ground truth)")
        from selfsrpe.estimators.oracle import OracleEstimator
        from simgen.dataset.formats_truth import open_ground_truth

        return OracleEstimator(open_ground_truth(data_dir, data_format, seed=seed))
    if name == "centroid":
        from selfsrpe.estimators.centroid import CentroidEstimator

        return CentroidEstimator()
    if name == "icp":
        from selfsrpe.estimators.icp import IcpEstimator

        return IcpEstimator(config, seed=seed)
    if path.exists():
        from selfsrpe.estimators.network import NetworkEstimator, load_network_estimator_config

        settings = load_network_estimator_config(config)
        return NetworkEstimator.from_checkpoint(path, sampler=settings.sampler,
                                                seed=settings.seed if seed is None else seed,
                                                upright_weight=settings.upright_weight,
                                                refinement_steps=settings.refinement_steps,
                                                pose_shape=settings.pose_shape,
                                                shape_weight=settings.shape_weight,
                                                refinement_learning_rate=settings.refinement_learning_rate,
                                                polish_iterations=settings.polish_iterations,
                                                refinement_distinct_poses=settings.refinement_distinct_poses,
                                                refinement_yaw_candidates=settings.refinement_yaw_candidates,
                                                refinement_half_turn_restarts=settings.refinement_half_turn_restarts,
                                                ray_alignment=settings.ray_alignment,
                                                table_contact=settings.table_contact,
                                                silhouette_width=settings.silhouette_width,
                                                lid_angle=settings.lid_angle,
                                                level_upright_deg=settings.level_upright_deg,
                                                fast_steps=settings.fast_steps,
                                                dense_posed_shape=settings.dense_posed_shape)
    raise ValueError(f"unknown estimator {name!r}: accepted {', '.join(BASELINES)}, a Self-SRPE checkpoint (.pt) "
                     "or the folder of a run holding model.pt")
