"""conf/ is the source of truth: params.yaml is its composition, every option composes and validates."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from edgeflow.core.config import load_stage_config
from edgeflow.core.errors import ConfigError
from edgeflow.params.compose import compose_params
from edgeflow.pipeline import STAGES, stage_config_class

REPO = Path(__file__).resolve().parents[2]
GROUPS = sorted(p.name for p in (REPO / "conf").iterdir() if p.is_dir() and p.name != "stages")


def test_committed_params_yaml_is_the_composition_of_conf():
    assert (REPO / "params.yaml").read_text() == compose_params(conf_dir=REPO / "conf"), (
        "params.yaml is stale: run 'edgeflow config compose' and commit it"
    )


def _options():
    for group in GROUPS:
        for option in sorted((REPO / "conf" / group).glob("*.yaml")):
            yield group, option.stem


@pytest.mark.parametrize(("group", "option"), list(_options()))
def test_every_group_option_composes_and_validates_for_every_stage(group, option):
    if group == "policy":
        overrides = (
            [f"policy@policy.act={option}"] if option == "act" else [f"policy@policy.diffusion={option}"]
        )
    else:
        overrides = [f"{group}={option}"]
    params = yaml.safe_load(compose_params(overrides, conf_dir=REPO / "conf"))
    for stage in STAGES:
        load_stage_config(stage_config_class(stage), params)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            ["task=nope"],
            "Could not find 'task/nope'; available options in 'task': sim_insertion, sim_transfer_cube",
        ),
        (
            ["profile=huge"],
            "available options in 'profile': default, paper, reference, reference-cpu, reference-small, smoke",
        ),
        (["collect.episodez=3"], "Could not override 'collect.episodez': no such key in conf/"),
    ],
)
def test_bad_overrides_fail_with_one_line(overrides, message):
    with pytest.raises(ConfigError) as exc:
        compose_params(overrides, conf_dir=REPO / "conf")
    assert message in str(exc.value) and "\n" not in str(exc.value)
