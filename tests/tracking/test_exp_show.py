"""``edgeflow exp show``: DVC's own experiment rows cut to the deployed point's headline numbers."""

from __future__ import annotations

import json
from pathlib import Path

from edgeflow.tracking.exp_show import MAX_WIDTH, format_table, headline_row
from tests.conftest import run_cmd


def _headline(root: Path, rel: str, data: dict) -> None:
    path = root / "artifacts" / rel / "headline.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))


def test_exp_show_prints_the_deployed_points_headline_in_160_columns(project: Path) -> None:
    """A real DVC repo (the pipeline's copy): the workspace row's numbers are the deployed precision's
    (params.yaml's precision.name) and the table, with long experiment names, fits 160 columns."""
    import yaml

    prec = yaml.safe_load((project / "params.yaml").read_text())["precision"]["name"]
    _headline(
        project, f"benchmark/{prec}", {"benchmark": {prec: {"p50_ms": 2.4567, "speedup_vs_eager": 7.49}}}
    )
    _headline(project, "benchmark/fp32", {"benchmark": {"fp32": {"p50_ms": 9.3, "speedup_vs_eager": 2.16}}})
    _headline(project, f"fidelity/{prec}", {"fidelity": {prec: {"worst_dim_max_pct": 4.83}}})
    _headline(project, "feasibility", {"feasibility": {"duty_cycle": 0.0123, "verdict_code": 2}})
    _headline(project, "eval", {"eval": {f"engine_{prec}": {"success_rate": 0.95}}})
    _headline(project, "select", {"select": {"act": {"success_rate": 0.8}}})
    out = run_cmd(["edgeflow", "exp", "show"], cwd=project).stdout
    lines = out.splitlines()
    assert lines[0].split()[:5] == ["experiment", "created", "profile", "precision", "n_steps"]
    work = next(line for line in lines if line.startswith("workspace"))
    assert work.split()[3:] == [prec, "chunk", "80%", "95%", "2.46", "7.49x", "4.83", "0.012", "feasible"]
    assert max(len(line) for line in lines) <= MAX_WIDTH


def test_a_row_without_metrics_shows_dashes_and_long_names_still_fit() -> None:
    row = {"Experiment": "a-rather-long-experiment-name", "rev": "f" * 40, "Created": "09:16 PM"}
    row |= {"precision.name": "bf16", "control.n_action_steps": 10, "base.profile": "reference-small"}
    h = headline_row(row)
    assert (h["experiment"], h["n_steps"], h["p50 ms"], h["verdict"]) == (row["Experiment"], "10", "-", "-")
    # A key two metrics files share comes prefixed with its file: still found.
    h = headline_row({**row, "artifacts/benchmark/bf16/headline.json:benchmark.bf16.p50_ms": 2.77})
    assert h["p50 ms"] == "2.77"
    assert max(len(line) for line in format_table([h, h]).splitlines()) <= MAX_WIDTH
