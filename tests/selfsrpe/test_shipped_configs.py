"""Every settings file in configs/ loads with the loader its name says, unknown keys and all."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from selfsrpe.envs.planner_config import load_planner_config
from selfsrpe.estimators.icp import load_icp_config
from selfsrpe.estimators.network import load_network_estimator_config
from selfsrpe.training.config import load_training_config

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
LOADERS = {"train": load_training_config, "network": load_network_estimator_config, "icp": load_icp_config,
           "planner": load_planner_config}


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.yaml")), ids=lambda p: p.name)
def test_each_shipped_config_loads(path):
    kind = path.stem.split("_")[0]
    assert kind in LOADERS, f"{path.name}: no loader for the prefix {kind!r}"
    LOADERS[kind](path)


def test_the_pile_training_differs_from_the_reference_only_where_it_assumes_upright_objects():
    reference = load_training_config(CONFIGS / "train_reference.yaml")
    pile = load_training_config(CONFIGS / "train_pile.yaml")
    assert pile.render.upright_fraction == 0.0 and pile.model.score.upright_weight == 0.0
    back = dataclasses.replace(pile, render=dataclasses.replace(pile.render, upright_fraction=reference.render.upright_fraction),
                               model=dataclasses.replace(pile.model, score=dataclasses.replace(
                                   pile.model.score, upright_weight=reference.model.score.upright_weight)))
    assert back == reference


def test_the_levelling_config_levels_and_turns_lids():
    settings = load_network_estimator_config(CONFIGS / "network_level_lid_angle.yaml")
    assert settings.level_upright_deg == 15.0 and settings.lid_angle is True and settings.upright_weight is None
    pile = load_network_estimator_config(CONFIGS / "network_no_upright_level_lid_angle.yaml")
    assert pile.level_upright_deg == 15.0 and pile.lid_angle is True and pile.upright_weight == 0.0


def test_the_lid_angle_configs_turn_it_on():
    assert load_network_estimator_config(CONFIGS / "network_lid_angle.yaml").lid_angle is True
    pile = load_network_estimator_config(CONFIGS / "network_no_upright_lid_angle.yaml")
    assert pile.lid_angle is True and pile.upright_weight == 0.0
