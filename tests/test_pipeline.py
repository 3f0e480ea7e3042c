"""The stage table (``edgeflow.pipeline.STAGES``): dvc.yaml, the stage modules and DEVELOPING.md agree."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from edgeflow.core.stage import reads_device
from edgeflow.pipeline import STAGES, device_stages, stage_config_class, stage_module

REPO = Path(__file__).resolve().parents[1]
DVC = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]


def test_dvc_yaml_has_exactly_the_stages_of_the_table():
    assert sorted(DVC) == sorted(STAGES), (
        "dvc.yaml's stages and edgeflow/<area>/stages/<stage>.py modules differ: "
        f"only in dvc.yaml {sorted(set(DVC) - set(STAGES))}, only as modules {sorted(set(STAGES) - set(DVC))}"
    )


@pytest.mark.parametrize("name", sorted(STAGES))
def test_each_stage_module_is_its_home(name):
    mod = stage_module(name)
    assert mod.__name__ == f"edgeflow.{mod.__name__.split('.')[1]}.stages.{name.replace('-', '_')}"
    assert name == mod.STAGE
    assert dataclasses.is_dataclass(mod.Config) and stage_config_class(name) is mod.Config
    assert callable(mod.run) and callable(mod.main)


@pytest.mark.parametrize("name", sorted(DVC))
def test_dvc_yaml_runs_the_stage_module(name):
    stage = DVC[name]
    matrix = list(stage.get("matrix", {}))
    expected = " ".join([f"python -m {STAGES[name]}", *(f"${{item.{k}}}" for k in matrix)])
    assert stage["cmd"] == expected, f"dvc.yaml stage {name}: cmd must be {expected!r}"


@pytest.mark.parametrize("name", sorted(DVC))
def test_dvc_yaml_params_match_what_each_stage_reads(name):
    declared = sorted(p for p in DVC[name].get("params", []) if isinstance(p, str))
    expected = sorted(f.name for f in dataclasses.fields(stage_config_class(name)))
    assert declared == expected, f"dvc.yaml stage {name}: params {declared} != sections read {expected}"


def test_device_bound_stages_are_those_that_read_device():
    assert device_stages() == {"build-engine", "camera-bench", "fidelity", "benchmark", "eval"}
    assert all(reads_device(stage_config_class(s)) == ("device" in DVC[s]["params"]) for s in STAGES)


def test_developing_md_stage_map_is_the_table():
    text = (REPO / "DEVELOPING.md").read_text()
    section = text.split("## Stage map", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `([a-z-]+)` \| `(edgeflow\.[a-z_.]+)` \|", section, flags=re.M)
    assert dict(rows) == STAGES and len(rows) == len(STAGES), "DEVELOPING.md's stage map is out of date"


def test_no_stage_needs_a_sys_path_guard():
    assert not (REPO / "stages").exists(), "stage entry points live in edgeflow.<area>.stages"
    offenders = [
        str(f.relative_to(REPO)) for f in (REPO / "src").rglob("*.py") if "del sys.path[0]" in f.read_text()
    ]
    assert not offenders, offenders


def test_a_stage_module_runs_as_python_dash_m():
    # `select` is also a standard-library module that subprocess imports: the stage named like it must
    # not shadow it (it never does with -m: sys.path[0] is the working directory, not the module's).
    proc = subprocess.run(
        [sys.executable, "-m", STAGES["select"], "--help"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "DVC stage select" in proc.stdout and f"python -m {STAGES['select']}" in proc.stdout


def test_remote_dispatch_reads_a_stage_commands_arguments_in_both_forms():
    from edgeflow.remote.dispatch import command_args

    assert command_args("python -m edgeflow.bench.stages.fidelity int8") == ["int8"]
    assert command_args("python -m edgeflow.data.stages.collect") == []
    assert command_args("python stages/remote_echo.py a b") == [
        "a",
        "b",
    ]  # a script (the remote tests' stage)
