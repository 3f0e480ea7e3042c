"""``edgeflow ui``: the links it prints point at runs the clone's store holds, and it says when none."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from tests.conftest import REPO, run_cmd


def _params(tmp_path: Path, experiment: str) -> Path:
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["base"]["experiment"] = experiment
    params["paths"]["artifacts"] = str(tmp_path / "artifacts")
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    return path


def test_ui_prints_links_to_the_runs_of_this_store(tmp_path: Path) -> None:
    import mlflow

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    env = {"MLFLOW_TRACKING_URI": uri}
    params = _params(tmp_path, "ui-test")
    empty = run_cmd(["edgeflow", "ui", "--no-serve", "--params", str(params)], cwd=tmp_path, env=env).stdout
    assert f"MLflow store: {uri}" in empty and "no run of this pipeline in it yet" in empty
    client = mlflow.MlflowClient(tracking_uri=uri)
    exp = client.create_experiment("ui-test")
    run = client.create_run(exp)
    (tmp_path / "artifacts" / "report").mkdir(parents=True)
    (tmp_path / "artifacts" / "report" / "mlflow_run.json").write_text(
        json.dumps({"run_id": run.info.run_id})
    )
    out = run_cmd(
        ["edgeflow", "ui", "--no-serve", "--params", str(params), "--port", "5011"], cwd=tmp_path, env=env
    ).stdout
    assert f"http://127.0.0.1:5011/#/experiments/{exp}/runs?workflowType=machine_learning" in out
    assert f"/#/experiments/{exp}/runs/{run.info.run_id}?workflowType=machine_learning" in out
