"""The grasp planner's settings as one typed configuration, loadable from YAML.

``PlannerConfig`` gathers what ``BestGraspPolicy`` takes: how grasp sets are generated
(``GraspSetConfig``), the feasibility checks and ranking weights (``GraspFeasibility``), the
world's near-vertical approaches (``vertical_approach``, ``vertical_ring``,
``vertical_ring_angle``) and how many ranked candidates are checked against the clouds
(``max_cloud_checks``). A YAML file gives any subset of these; unknown keys are
errors that name the file and the key::

    # configs/planner_unfiltered.yaml (the planner before 2026-12-18)
    grasp_set:
      min_antipodal: null
    vertical_approach: false

``scripts/grasp_benchmark.py --planner FILE`` runs every estimator with it and records it in
``results.json``; ``--planner-for RECIPE ESTIMATOR FILE`` gives one estimator its own.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from selfsrpe.envs.action_adapter import VERTICAL_RING, VERTICAL_RING_ANGLE, GraspFeasibility
from selfsrpe.envs.grasp_sets import GraspSetConfig
from simgen.config import ConfigError, as_plain_dict, load_dataclass, load_yaml_mapping


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Settings of ``BestGraspPolicy`` (the defaults are the benchmark's planner)."""

    grasp_set: GraspSetConfig = GraspSetConfig()
    feasibility: GraspFeasibility = GraspFeasibility()
    vertical_approach: bool = True
    #: With ``vertical_approach``: directions around straight down, and their angle from it (degrees).
    vertical_ring: int = VERTICAL_RING
    vertical_ring_angle: float = VERTICAL_RING_ANGLE
    max_cloud_checks: int = 200

    def __post_init__(self) -> None:
        if self.vertical_ring < 0:
            raise ConfigError(f"vertical_ring: must be >= 0, got {self.vertical_ring}")
        if not 0.0 <= self.vertical_ring_angle < 90.0:
            raise ConfigError(f"vertical_ring_angle: must lie in [0, 90) degrees, got {self.vertical_ring_angle}")
        if self.max_cloud_checks < 1:
            raise ConfigError(f"max_cloud_checks: must be >= 1, got {self.max_cloud_checks}")

    def to_dict(self) -> dict:
        """Plain nested dict (YAML/JSON ready)."""
        return as_plain_dict(self)


def load_planner_config(path: str | Path | None) -> PlannerConfig:
    """The ``PlannerConfig`` of a YAML file (any subset of the fields); the defaults when None."""
    if path is None:
        return PlannerConfig()
    return load_dataclass(PlannerConfig, load_yaml_mapping(path), str(path))
