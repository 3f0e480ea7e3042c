"""Typed config loading: strict keys, types, choices, one-line errors."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import pytest
import yaml

from edgeflow.core.config import from_dict, load_stage_config, read_params, to_dict
from edgeflow.core.errors import ConfigError
from edgeflow.core.sections import BaseConfig, PathsConfig, TaskConfig


@dataclass(frozen=True)
class Inner:
    # a rate
    rate_hz: float
    mode: Literal["a", "b"] = "a"


@dataclass(frozen=True)
class Outer:
    name: str
    inner: Inner
    sizes: list[int] = field(default_factory=list)
    maybe: int | None = None

    def __post_init__(self) -> None:
        if self.name == "bad":
            raise ValueError("name may not be 'bad'")


def test_from_dict_builds_nested_and_converts_int_to_float():
    cfg = from_dict(Outer, {"name": "x", "inner": {"rate_hz": 10}, "sizes": [1, 2], "maybe": None})
    assert cfg.inner.rate_hz == 10.0 and isinstance(cfg.inner.rate_hz, float)
    assert cfg.sizes == [1, 2] and cfg.maybe is None
    assert to_dict(cfg) == {
        "name": "x",
        "inner": {"rate_hz": 10.0, "mode": "a"},
        "sizes": [1, 2],
        "maybe": None,
    }


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (
            {"name": "x", "inner": {"rate_hz": 1}, "sise": []},
            "sise: unknown key; valid keys: inner, maybe, name, sizes",
        ),
        ({"name": "x", "inner": {"rate_hz": "fast"}}, "inner.rate_hz: expected a number, got 'fast'"),
        (
            {"name": "x", "inner": {"rate_hz": 1, "mode": "c"}},
            "inner.mode: 'c' is not a valid choice; valid: a, b",
        ),
        ({"name": "x", "inner": {"rate_hz": True}}, "inner.rate_hz: expected a number, got True"),
        ({"name": "x", "inner": {"rate_hz": 1}, "sizes": [1, "2"]}, "sizes[1]: expected an integer, got '2'"),
        ({"inner": {"rate_hz": 1}}, "name: missing required key"),
        ({"name": "???", "inner": {"rate_hz": 1}}, "name: must be given"),
        ({"name": "bad", "inner": {"rate_hz": 1}}, "name may not be 'bad'"),
    ],
)
def test_from_dict_errors_are_one_line_and_name_the_key(data, message):
    with pytest.raises(ConfigError) as exc:
        from_dict(Outer, data)
    assert message in str(exc.value)
    assert "\n" not in str(exc.value)


@dataclass(frozen=True)
class _TaskStage:
    base: BaseConfig
    paths: PathsConfig
    task: TaskConfig


def test_load_stage_config_reads_only_declared_sections(tmp_path):
    params = read_params("params.yaml")
    params["unrelated"] = {"anything": object()}  # not read, so never validated
    cfg = load_stage_config(_TaskStage, params)
    assert cfg.task.state_dim > 0 and cfg.paths.stage_dir("collect").as_posix() == "artifacts/collect"


def test_task_validation_rejects_inconsistent_rates():
    params = read_params("params.yaml")
    params["task"] = {**params["task"], "record_fps": 30, "sim_fps": 50}
    with pytest.raises(ConfigError, match=r"sim_fps \(50\) must be a multiple of record_fps \(30\)"):
        load_stage_config(_TaskStage, params)


def test_missing_and_malformed_params_file(tmp_path):
    with pytest.raises(ConfigError, match="not found; run 'edgeflow config compose'"):
        read_params(tmp_path / "params.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: [unclosed\n")
    with pytest.raises(ConfigError, match="is not valid YAML"):
        read_params(bad)
    missing = tmp_path / "partial.yaml"
    missing.write_text(yaml.safe_dump({"base": {"profile": "smoke"}}))
    with pytest.raises(ConfigError, match="paths: section missing from params.yaml"):
        load_stage_config(_TaskStage, missing)
