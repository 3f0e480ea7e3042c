"""collect → dataset under real DVC (repro, no-op repro, exp run -S) with the real MLflow store."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import yaml

from tests.conftest import run_cmd

pytestmark = [pytest.mark.slow, pytest.mark.sim]


def _smoke_project(project: Path) -> None:
    """Make the copy's default profile the smoke one, so `dvc exp run` composes smoke sizes."""
    config = project / "conf" / "config.yaml"
    text = config.read_text()
    assert "  - profile: default\n" in text
    config.write_text(text.replace("  - profile: default\n", "  - profile: smoke\n"))
    run_cmd(["edgeflow", "config", "compose"], cwd=project)
    run_cmd(
        ["git", "commit", "-qam", "smoke profile"],
        cwd=project,
        env={
            "GIT_AUTHOR_NAME": "t",
            "GIT_AUTHOR_EMAIL": "t@t",
            "GIT_COMMITTER_NAME": "t",
            "GIT_COMMITTER_EMAIL": "t@t",
        },
    )


def test_repro_then_noop_then_exp_run_reruns_both_and_mlflow_shows_the_runs(project, mlflow_uri):
    from mlflow.tracking import MlflowClient

    _smoke_project(project)
    started_ms = int(time.time() * 1000)
    run_cmd(["dvc", "repro", "dataset"], cwd=project, timeout=900)
    split = json.loads((project / "artifacts/dataset/split.json").read_text())
    assert len(split["train_episodes"]) + len(split["heldout_episodes"]) == 2
    assert (project / "artifacts/collect/dataset/meta/info.json").is_file()

    again = run_cmd(["dvc", "repro", "dataset"], cwd=project)
    assert "didn't change, skipping" in again.stdout and "Running stage" not in again.stdout

    run_cmd(
        ["dvc", "exp", "run", "dataset", "-S", "collect.episodes=3", "-n", "three"], cwd=project, timeout=900
    )
    params = yaml.safe_load((project / "params.yaml").read_text())
    assert params["collect"]["episodes"] == 3 and params["base"]["profile"] == "smoke"
    assert json.loads((project / "artifacts/collect/metrics.json").read_text())["collect"]["episodes"] == 3
    assert json.loads((project / "artifacts/dataset/metrics.json").read_text())["dataset"]["episodes"] == 3
    shown = run_cmd(["dvc", "metrics", "show", "--json"], cwd=project).stdout
    assert "expert_success_rate" in shown

    client = MlflowClient(mlflow_uri)
    exp = client.get_experiment_by_name(params["base"]["experiment"])
    runs = client.search_runs([exp.experiment_id], f"attributes.start_time >= {started_ms}")
    by_stage = {}
    for r in runs:
        by_stage.setdefault(r.data.tags.get("stage"), []).append(r)
    assert len(by_stage.get("collect", [])) == 2 and len(by_stage.get("dataset", [])) == 2
    for stage in ("collect", "dataset"):
        tagged = [r for r in by_stage[stage] if r.data.tags.get("dvc_experiment") == "three"]
        assert len(tagged) == 1, [r.data.tags for r in by_stage[stage]]
        tags = tagged[0].data.tags
        assert tags["git_commit"] != "unknown" and len(tags["params_hash"]) == 16
        assert tagged[0].info.status == "FINISHED"
    assert (
        "input.dataset" in [r for r in by_stage["dataset"] if r.data.tags.get("dvc_experiment")][0].data.tags
    )
