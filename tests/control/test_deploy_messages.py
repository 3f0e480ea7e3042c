"""What deploy and the bench verbs tell a user: help for every option, logs where git ignores them,
no lateness quoted for a run without overruns, and an SO-101 hint naming the flag deploy takes."""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

import pytest

from edgeflow.cli import build_parser
from edgeflow.control.deploy import DEFAULT_LOG_ROOT, overrun_text

REPO = Path(__file__).resolve().parents[2]


def _sub(parser: argparse.ArgumentParser, *names: str) -> argparse.ArgumentParser:
    for name in names:
        action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = action.choices[name]
    return parser


@pytest.mark.parametrize(("verb", "option"), [("train", "--out"), ("train", "--policy"), ("eval", "--out")])
def test_every_bench_option_has_help(verb: str, option: str) -> None:
    p = _sub(build_parser(), "bench", verb)
    action = next(a for a in p._actions if option in a.option_strings)
    assert action.help and "default" in action.help


def test_no_lateness_is_quoted_without_an_overrun() -> None:
    assert overrun_text(0, -20.0) == "0 overruns"
    assert overrun_text(1, 4.25) == "1 overrun (worst +4.2 ms late)"
    assert overrun_text(3, 12.0) == "3 overruns (worst +12.0 ms late)"


def test_deploy_logs_default_to_a_git_ignored_folder() -> None:
    probe = REPO / DEFAULT_LOG_ROOT / "20260101-000000" / "episodes.jsonl"
    out = subprocess.run(["git", "check-ignore", "-q", str(probe)], cwd=REPO, check=False)
    assert out.returncode == 0, f"{probe} is not ignored by git"


def test_the_so101_hint_names_the_params_flag() -> None:
    from edgeflow.control.robots.so101 import SO101Robot
    from edgeflow.core.errors import ConfigError
    from tests.conftest import sim_task_config

    with pytest.raises(ConfigError, match="12 joints") as err:
        SO101Robot(sim_task_config(), {})  # the simulator's 14-joint task
    assert "--params params-so101.yaml" in str(err.value)
