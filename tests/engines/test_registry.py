"""A built engine through the MLflow Model Registry and back (real store, real ONNX Runtime engine):
registered, resolved by alias on the host, and the resolved folder runs exactly as the original."""

from __future__ import annotations

import mlflow
import numpy as np

from edgeflow.engines import load_engine_policy
from edgeflow.tracking.models import log_model_folder, register_engine, resolve_model_uri
from edgeflow.tracking.run import ensure_experiment

from .conftest import observation


def test_registered_engine_resolves_to_a_folder_that_runs_identically(built_engines, tmp_path, mlflow_uri):
    mlflow.set_tracking_uri(mlflow_uri)
    exp_id = ensure_experiment("t-engine-registry")
    folder = built_engines["int8"]
    with mlflow.start_run(experiment_id=exp_id) as run:
        log_model_folder(folder, kind="engine", name="engine-int8", run_id=run.info.run_id)
    mv = register_engine(
        folder,
        registered_name="t-int8",
        alias="deployed",
        tags={"precision": "int8"},
        run_id=run.info.run_id,
        experiment_id=exp_id,
    )
    assert mv.run_id == run.info.run_id  # the version links back to the build-engine run
    got = resolve_model_uri("models:/t-int8@deployed", cache_dir=tmp_path / "cache")
    obs = observation(3)
    want = load_engine_policy(folder).predict_chunk(obs)
    np.testing.assert_array_equal(load_engine_policy(got).predict_chunk(obs), want)
