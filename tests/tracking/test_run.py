"""One MLflow run per stage execution, in a real SQLite store, queried with MlflowClient."""

from __future__ import annotations

import json

import pytest
from mlflow.tracking import MlflowClient

from edgeflow.core.artifacts import read_json
from edgeflow.stage import run_stage
from edgeflow.tracking import stage_run


def test_stage_run_records_tags_params_metrics_and_metrics_json(tmp_path, mlflow_uri, monkeypatch):
    monkeypatch.setenv("DVC_EXP_NAME", "exp-smoke")
    src = tmp_path / "in.txt"
    src.write_text("x")
    metrics_path = tmp_path / "metrics.json"
    with stage_run(
        "build-engine@int8",
        experiment="t-track",
        params={"a": {"b": 1}},
        inputs={"onnx": src},
        metrics_path=metrics_path,
    ) as run:
        run.log_metrics({"loss": 1.0}, step=0)
        run.log_metrics({"loss": 0.5}, step=1)
        run.log_metrics({"latency_ms": {"p50": 3.5}, "ok": 1})
    client = MlflowClient(mlflow_uri)
    got = client.get_run(run.run_id)
    assert got.info.status == "FINISHED"
    assert got.data.tags["stage"] == "build-engine" and got.data.tags["stage_item"] == "build-engine@int8"
    assert got.data.tags["dvc_experiment"] == "exp-smoke"
    assert len(got.data.tags["input.onnx"]) == 16 and len(got.data.tags["params_hash"]) == 16
    assert got.data.params["a.b"] == "1"
    assert [m.value for m in client.get_metric_history(run.run_id, "loss")] == [1.0, 0.5]
    assert json.loads(metrics_path.read_text()) == {"latency_ms": {"p50": 3.5}, "ok": 1.0}


def test_failed_stage_marks_run_failed_and_writes_nothing(tmp_path, mlflow_uri):
    out = tmp_path / "artifacts" / "s"

    def body(cfg, ctx):
        ctx.tracker.log_metrics({"x": 1})
        raise RuntimeError("stage crashed")

    with pytest.raises(RuntimeError):
        run_stage("s", {"k": 1}, body, out_dir=out, experiment="t-fail")
    assert not out.exists()
    runs = MlflowClient(mlflow_uri).search_runs(
        [MlflowClient(mlflow_uri).get_experiment_by_name("t-fail").experiment_id]
    )
    assert [r.info.status for r in runs] == ["FAILED"]


def test_run_stage_writes_metrics_and_run_id_into_the_output(tmp_path, mlflow_uri):
    out = tmp_path / "artifacts" / "s"
    run_stage(
        "s",
        {"k": 1},
        lambda cfg, ctx: ctx.tracker.log_metrics({"s": {"value": 2}}),
        out_dir=out,
        experiment="t-ok",
    )
    assert read_json(out / "metrics.json") == {"s": {"value": 2.0}}
    run_id = read_json(out / "mlflow_run.json")["run_id"]
    assert MlflowClient(mlflow_uri).get_run(run_id).data.metrics == {"s.value": 2.0}
    assert "metrics.json" in read_json(out / "manifest.json")["files"]
