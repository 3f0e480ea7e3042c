"""conf/ is the source of truth: params.yaml is its composition, every option composes and validates."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from edgeflow.core.compose import compose_params
from edgeflow.core.config import load_stage_config
from edgeflow.core.errors import ConfigError
from edgeflow.pipeline import STAGE_CONFIGS, stage_config_class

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
    for stage in STAGE_CONFIGS:
        load_stage_config(stage_config_class(stage), params)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            ["task=nope"],
            "Could not find 'task/nope'; available options in 'task': sim_insertion, sim_transfer_cube",
        ),
        (["profile=huge"], "available options in 'profile': default, paper, reference, reference-cpu, reference-small, smoke"),
        (["collect.episodez=3"], "Could not override 'collect.episodez': no such key in conf/"),
    ],
)
def test_bad_overrides_fail_with_one_line(overrides, message):
    with pytest.raises(ConfigError) as exc:
        compose_params(overrides, conf_dir=REPO / "conf")
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_dvc_yaml_params_match_what_each_stage_reads():
    dvc = yaml.safe_load((REPO / "dvc.yaml").read_text())
    for name, stage in dvc["stages"].items():
        assert name in STAGE_CONFIGS, f"stage {name} has no entry in edgeflow.pipeline.STAGE_CONFIGS"
        declared = sorted(p for p in stage.get("params", []) if isinstance(p, str))
        expected = sorted(f.name for f in stage_config_class(name).__dataclass_fields__.values())
        assert declared == expected, f"dvc.yaml stage {name}: params {declared} != sections read {expected}"


def test_every_stage_lists_its_entry_point_and_library_packages_in_deps():
    dvc = yaml.safe_load((REPO / "dvc.yaml").read_text())
    for name, stage in dvc["stages"].items():
        deps = stage.get("deps", [])
        script = f"stages/{name.replace('-', '_')}.py"
        assert script in deps, f"stage {name}: deps must list its entry point {script}"
        assert "src/edgeflow/core" in deps, f"stage {name}: deps must list src/edgeflow/core"
        module = STAGE_CONFIGS[name].split(":")[0]
        pkg = "src/" + "/".join(module.split(".")[:2])
        assert pkg in deps, f"stage {name}: deps must list the package it imports ({pkg})"


def test_every_stage_script_drops_stages_dir_from_sys_path_first():
    """stages/select.py would shadow the stdlib's select (socket, subprocess …) for every stage run as
    `python stages/<x>.py`; each script must drop its folder from sys.path before other imports."""
    import subprocess
    import sys

    for script in sorted((REPO / "stages").glob("*.py")):
        code = script.read_text()
        first_import = code.index("\nfrom edgeflow") if "\nfrom edgeflow" in code else len(code)
        assert "del sys.path[0]" in code[:first_import], (
            f"{script.name}: add the sys.path guard (see stages/collect.py)"
        )
    proc = subprocess.run(
        [sys.executable, str(REPO / "stages" / "collect.py"), "--help"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert proc.returncode == 0 and "DVC stage collect" in proc.stdout, proc.stderr
