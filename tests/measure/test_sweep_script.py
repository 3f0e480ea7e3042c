"""scripts/bench_sweep.py's own logic: the sweep it queues is one every profile's policies accept, and a
failed sweep point is recognised as failed (a failed point finishes fast; timing it would flatter)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.conftest import REPO, VENV_BIN


@pytest.fixture(scope="module")
def bench_sweep():
    spec = importlib.util.spec_from_file_location("bench_sweep", REPO / "scripts" / "bench_sweep.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_sweep"] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("profile", ["smoke", "default", "reference-small"])
def test_sweep_values_are_accepted_by_every_policy(bench_sweep, tmp_path: Path, profile: str) -> None:
    out = tmp_path / "params.yaml"
    subprocess.run(
        [str(VENV_BIN / "edgeflow"), "config", "compose", f"profile={profile}", "-o", str(out)],
        cwd=REPO,
        check=True,
        capture_output=True,
    )
    params = yaml.safe_load(out.read_text())
    n = bench_sweep.longest_common_chunk(params)
    assert 1 <= n <= params["policy"]["act"]["chunk_size"]
    assert n <= params["policy"]["diffusion"]["n_action_steps"]
    assert bench_sweep.sweep_args(params)[-1] == f"control.n_action_steps=1,{n}"


def _exp(name: str, precision: str, n: int, error: dict | None) -> dict:
    params = {"precision": {"name": precision}, "control": {"n_action_steps": n}}
    data = {
        "params": {"params.yaml": {"data": params}},
        "metrics": {"artifacts/eval/headline.json": {"data": {"eval": {"x": {"success_rate": 0.5}}}}},
    }
    return {"revs": [{"name": name, "error": error, "data": data}]}


def test_failed_points_are_marked(bench_sweep) -> None:
    show = [
        {
            "experiments": [
                _exp("ok-point", "fp32", 1, None),
                _exp("bad-point", "int8", 10, {"msg": "Experiment run failed", "type": ""}),
            ]
        }
    ]
    points = bench_sweep.points_of(show)
    assert points["fp32/n1"]["error"] is None
    assert points["fp32/n1"]["metrics"] == {"artifacts/eval/headline.json:eval.x.success_rate": 0.5}
    assert points["int8/n10"]["error"] == "Experiment run failed"
