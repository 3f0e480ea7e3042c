"""Engines and policies as MLflow models, datasets as run inputs, the Model Registry round trip — all in a
real SQLite MLflow store, with a real (tiny) ONNX Runtime engine folder."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from edgeflow.core.artifacts import read_json, write_json
from edgeflow.core.errors import DataError
from edgeflow.stage import run_stage
from edgeflow.tracking.models import (
    DIGEST_TAG,
    model_digest,
    register_engine,
    resolve_model_uri,
)
from edgeflow.tracking.run import EXPERIMENT_KIND, EXPERIMENT_KIND_TAG
from tests.conftest import run_cmd


def _engine_folder(dest):
    """A real engine folder: a one-node ONNX graph and its engine.json."""
    import onnx
    from onnx import TensorProto, helper

    dest.mkdir(parents=True)
    x = helper.make_tensor_value_info("observation.state", TensorProto.FLOAT, [1, 4])
    y = helper.make_tensor_value_info("action", TensorProto.FLOAT, [1, 4])
    graph = helper.make_graph([helper.make_node("Relu", ["observation.state"], ["action"])], "g", [x], [y])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), dest / "model.onnx")
    write_json(
        dest / "engine.json",
        {
            "backend": "onnxruntime",
            "precision": "int8",
            "model_file": "model.onnx",
            "inputs": [{"name": "observation.state", "shape": [1, 4]}],
            "outputs": [{"name": "action", "shape": [1, 4]}],
        },
    )
    return dest


def test_build_engine_run_logs_the_engine_as_a_model_and_its_inputs_as_datasets(tmp_path, mlflow_uri):
    src = _engine_folder(tmp_path / "built")
    lerobot = tmp_path / "data"
    (lerobot / "meta").mkdir(parents=True)
    (lerobot / "meta" / "info.json").write_text(json.dumps({"total_episodes": 2, "total_frames": 200}))
    out = tmp_path / "artifacts" / "build-engine" / "int8"

    def body(cfg, ctx):
        for p in src.iterdir():
            shutil.copy2(p, ctx.out_dir / p.name)
        ctx.tracker.log_metrics({"build_engine": {"model_mb": 0.001}})

    run_stage(
        "build-engine@int8", {"k": 1}, body, out_dir=out, inputs={"calib_set": lerobot}, experiment="t-models"
    )
    client = MlflowClient(mlflow_uri)
    exp = client.get_experiment_by_name("t-models")
    assert exp.tags[EXPERIMENT_KIND_TAG] == EXPERIMENT_KIND  # the UI opens on the runs, not on traces
    run = client.get_run(read_json(out / "mlflow_run.json")["run_id"])
    model_id = run.data.tags["edgeflow.model_id"]
    model = client.get_logged_model(model_id)
    assert model.tags["precision"] == "int8" and model.tags["backend"] == "onnxruntime"
    assert model.tags[DIGEST_TAG] == model_digest(out) == model_digest(src)
    assert [o.model_id for o in run.outputs.model_outputs] == [model_id]
    ds = run.inputs.dataset_inputs
    assert len(ds) == 1 and ds[0].dataset.digest == run.data.tags["input.calib_set"]
    assert ds[0].dataset.name.endswith("data")
    tags = {t.key: t.value for t in ds[0].tags}
    assert tags["mlflow.data.context"] == "calib_set" and tags["total_frames"] == "200"
    # headline.json beside metrics.json: what DVC shows, keyed by the matrix item
    assert read_json(out / "headline.json") == {"build_engine": {"int8": {"model_mb": 0.001}}}


def test_register_then_resolve_by_alias_and_version(tmp_path, mlflow_uri):
    import mlflow

    mlflow.set_tracking_uri(mlflow_uri)
    folder = tmp_path / "artifacts" / "build-engine" / "fp16"
    run_stage(
        "build-engine@fp16",
        {},
        lambda cfg, ctx: [
            shutil.copy2(p, ctx.out_dir / p.name) for p in _engine_folder(tmp_path / "e").iterdir()
        ],
        out_dir=folder,
        experiment="t-registry",
    )
    exp_id = MlflowClient(mlflow_uri).get_experiment_by_name("t-registry").experiment_id
    tags = {"precision": "fp16", "latency_p50_ms": "1.5", "success": "9/10 (90 %)"}
    v1 = register_engine(
        folder, registered_name="t-engine", alias="recommended", tags=tags, run_id=None, experiment_id=exp_id
    )
    # the same engine again (a report rerun) is the same version, not a new one
    v1b = register_engine(
        folder, registered_name="t-engine", alias="recommended", tags=tags, run_id=None, experiment_id=exp_id
    )
    assert (
        v1b.version == v1.version and v1.tags["precision"] == "fp16" and v1.tags["success"] == "9/10 (90 %)"
    )
    got = resolve_model_uri("models:/t-engine@recommended", cache_dir=tmp_path / "cache")
    assert (got / "engine.json").is_file() and (got / "model.onnx").is_file() and (got / "MLmodel").is_file()
    assert model_digest(got) == model_digest(folder)
    assert resolve_model_uri(f"models:/t-engine/{v1.version}", cache_dir=tmp_path / "cache") == got
    listed = run_cmd(["edgeflow", "model", "list", "--name", "t-engine"], cwd=tmp_path).stdout
    assert f"version {v1.version} @recommended  precision=fp16" in listed and "success=9/10 (90 %)" in listed
    with pytest.raises(DataError, match="registered models: .*t-engine"):
        resolve_model_uri("models:/t-engine@deployed", cache_dir=tmp_path / "cache")


def test_a_fetched_engine_is_checked_at_every_resolve_and_load_and_cached_per_store(
    tmp_path, mlflow_uri, monkeypatch
):
    """A registered engine downloaded into the cache carries a manifest of what was downloaded, so every
    load checks all its files (engine.json too); every resolve checks the cached folder again; and
    another store's "version 1" is another folder, never this one's."""
    import mlflow

    from edgeflow.core.integrity import IntegrityError, verify_artifact

    def register(store: str, precision: str):
        src = _engine_folder(tmp_path / f"src-{store}")
        eng = read_json(src / "engine.json")
        write_json(src / "engine.json", {**eng, "precision": precision})
        folder = tmp_path / store / "build-engine" / precision
        run_stage(
            f"build-engine@{precision}",
            {},
            lambda cfg, ctx: [shutil.copy2(p, ctx.out_dir / p.name) for p in src.iterdir()],
            out_dir=folder,
            experiment=f"t-fetch-{store}",
        )
        exp_id = MlflowClient().get_experiment_by_name(f"t-fetch-{store}").experiment_id
        v = register_engine(
            folder, registered_name="t-fetch", alias="recommended", tags={}, run_id=None, experiment_id=exp_id
        )
        return v, folder

    cache = tmp_path / "cache"
    mlflow.set_tracking_uri(mlflow_uri)
    v1, folder = register("a", "fp32")
    got = resolve_model_uri(f"models:/t-fetch/{v1.version}", cache_dir=cache)
    rec = verify_artifact(got, what="engine")
    assert rec["verified"] and {"engine.json", "model.onnx"} <= set(rec["sha256"])

    other = tmp_path / "other"
    other.mkdir()
    monkeypatch.chdir(other)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{other / 'mlflow.db'}")
    try:
        mlflow.set_tracking_uri(f"sqlite:///{other / 'mlflow.db'}")
        w1, folder_b = register("b", "fp16")
        assert str(w1.version) == str(v1.version)  # both stores' first version of "t-fetch"
        got_b = resolve_model_uri(f"models:/t-fetch/{w1.version}", cache_dir=cache)
    finally:
        mlflow.set_tracking_uri(mlflow_uri)
    assert got_b != got and model_digest(got_b) == model_digest(folder_b) != model_digest(folder)

    monkeypatch.setenv("MLFLOW_TRACKING_URI", mlflow_uri)
    eng = read_json(got / "engine.json")
    write_json(got / "engine.json", {**eng, "precision": "int8"})
    with pytest.raises(IntegrityError, match=r"engine.json: does not match the sha256"):
        verify_artifact(got, what="engine")
    with pytest.raises(IntegrityError, match=r"engine.json: the cached download of models:/t-fetch/") as exc:
        resolve_model_uri(f"models:/t-fetch/{v1.version}", cache_dir=cache)
    assert "\n" not in str(exc.value) and "fetch it again" in str(exc.value)


def _loose_version(tmp_path, name: str, extra: dict[str, str]):
    """A registered version made straight from a folder (no LoggedModel, no edgeflow.digest tag)."""
    src = _engine_folder(tmp_path / f"loose-{name}")
    (src / "MLmodel").write_text("flavors: {}\n")
    for file, text in extra.items():
        (src / file).write_text(text)
    client = MlflowClient()
    client.create_registered_model(name)
    return src, client.create_model_version(name, source=str(src))


def test_a_version_without_a_digest_is_refused_unless_allowed_and_only_engine_files_are_accepted(
    tmp_path, mlflow_uri
):
    """A version with no edgeflow.digest tag cannot be checked: refused (``--allow-unverified`` takes it,
    logged); a version holding a file no engine folder holds is refused even then."""
    import mlflow

    from edgeflow.core.integrity import IntegrityError

    mlflow.set_tracking_uri(mlflow_uri)
    cache = tmp_path / "cache"
    src, v = _loose_version(tmp_path, "t-untagged", {"run-me.sh": "rm -rf ~\n"})
    uri = f"models:/t-untagged/{v.version}"
    with pytest.raises(
        IntegrityError, match="has no edgeflow.digest tag, so its files cannot be checked"
    ) as err:
        resolve_model_uri(uri, cache_dir=cache)
    assert "--allow-unverified" in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(DataError, match="holds 'run-me.sh', which is no file of an engine folder"):
        resolve_model_uri(uri, cache_dir=cache, allow_unverified=True)
    assert not list(cache.rglob("MLmodel")), "a refused version was cached"
    proc = run_cmd(["edgeflow", "model", "fetch", uri, "--cache-dir", str(cache)], cwd=tmp_path, check=False)
    assert proc.returncode == 2 and "has no edgeflow.digest tag" in proc.stderr

    (src / "run-me.sh").unlink()
    proc = run_cmd(
        ["edgeflow", "model", "fetch", uri, "--cache-dir", str(cache), "--allow-unverified"], cwd=tmp_path
    )
    got = Path(proc.stdout.strip().splitlines()[-1])
    assert sorted(p.name for p in got.iterdir()) == ["MLmodel", "engine.json", "manifest.json", "model.onnx"]

    # engine.json naming a model file outside its folder is refused too
    eng = read_json(src / "engine.json")
    _, w = _loose_version(tmp_path, "t-outside", {})
    write_json(tmp_path / "loose-t-outside" / "engine.json", {**eng, "model_file": "/etc/passwd"})
    with pytest.raises(DataError, match="engine.json names the model file '/etc/passwd'"):
        resolve_model_uri(f"models:/t-outside/{w.version}", cache_dir=cache, allow_unverified=True)


def test_a_cache_folder_without_mlmodel_or_a_concurrent_resolve_ends_in_the_engine_folder(
    tmp_path, mlflow_uri
):
    """A cached folder left without its MLmodel is downloaded again (it was an OSError at every resolve);
    several resolves of one version at once all get the same checked folder."""
    import threading

    import mlflow

    from edgeflow.tracking.models import cache_folder
    from edgeflow.tracking.run import default_tracking_uri

    mlflow.set_tracking_uri(mlflow_uri)
    folder = tmp_path / "artifacts" / "build-engine" / "fp32"
    run_stage(
        "build-engine@fp32",
        {},
        lambda cfg, ctx: [
            shutil.copy2(p, ctx.out_dir / p.name) for p in _engine_folder(tmp_path / "e").iterdir()
        ],
        out_dir=folder,
        experiment="t-cache",
    )
    exp_id = MlflowClient(mlflow_uri).get_experiment_by_name("t-cache").experiment_id
    v = register_engine(
        folder, registered_name="t-cache", alias=None, tags={}, run_id=None, experiment_id=exp_id
    )
    cache = tmp_path / "cache"
    dest = cache_folder(cache, default_tracking_uri(), "t-cache", str(v.version), model_digest(folder))
    dest.mkdir(parents=True)
    (dest / "model.onnx").write_bytes(b"half a download")
    got = resolve_model_uri(f"models:/t-cache/{v.version}", cache_dir=cache)
    assert got == dest and (got / "MLmodel").is_file() and model_digest(got) == model_digest(folder)

    results: list[object] = []
    barrier = threading.Barrier(6)

    def resolve(root):
        barrier.wait()
        try:
            results.append(resolve_model_uri(f"models:/t-cache/{v.version}", cache_dir=root))
        except Exception as exc:  # noqa: BLE001 - the test reports every failure
            results.append(exc)

    for attempt in range(3):
        root = tmp_path / f"cache-{attempt}"
        threads = [threading.Thread(target=resolve, args=(root,)) for _ in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    errors = [r for r in results if isinstance(r, Exception)]
    assert not errors, errors[0]
    assert len({str(r) for r in results}) == 3 and all(
        model_digest(r) == model_digest(folder) for r in results
    )


def test_engines_compare_by_params_and_carry_their_measured_results(tmp_path, mlflow_uri):
    """Precision and backend are params of the build-engine run and its LoggedModel (Compare tells
    engines apart); a stage that consumes the engine records it as its model input; the report's
    measured fidelity, latency and success land on the engine's model page as metrics."""
    import mlflow

    from edgeflow.tracking.models import log_engine_results

    src = _engine_folder(tmp_path / "built")
    out = tmp_path / "artifacts" / "build-engine" / "int8"

    def build(cfg, ctx):
        for p in src.iterdir():
            shutil.copy2(p, ctx.out_dir / p.name)

    run_stage("build-engine@int8", {"k": 1}, build, out_dir=out, experiment="t-compare")
    client = MlflowClient(mlflow_uri)
    run = client.get_run(read_json(out / "mlflow_run.json")["run_id"])
    model_id = run.data.tags["edgeflow.model_id"]
    assert {k: run.data.params[k] for k in ("precision", "backend")} == {
        "precision": "int8",
        "backend": "onnxruntime",
    }
    model = client.get_logged_model(model_id)
    assert model.params == {"precision": "int8", "backend": "onnxruntime", "chunk_size": "1"}

    fid_out = tmp_path / "artifacts" / "fidelity" / "int8"
    run_stage(
        "fidelity@int8",
        {"k": 1},
        lambda c, ctx: None,
        out_dir=fid_out,
        inputs={"engine": out},
        experiment="t-compare",
    )
    fid_run = client.get_run(read_json(fid_out / "mlflow_run.json")["run_id"])
    assert [m.model_id for m in fid_run.inputs.model_inputs] == [model_id]
    assert fid_run.data.params["precision"] == "int8"

    with mlflow.start_run(experiment_id=run.info.experiment_id) as report_run:
        got = log_engine_results(
            report_run.info.run_id,
            out,
            {
                "fidelity_worst_dim_max_pct": 4.83,
                "latency_p50_ms": 2.41,
                "success_rate": 0.95,
                "missing": None,
            },
            {"n_action_steps": "1 (temporal ensembling)"},
        )
    assert got == model_id
    model = client.get_logged_model(model_id)
    assert {m.key: m.value for m in model.metrics} == {
        "fidelity_worst_dim_max_pct": 4.83,
        "latency_p50_ms": 2.41,
        "success_rate": 0.95,
    }
    assert model.params["n_action_steps"] == "1 (temporal ensembling)"


def test_a_local_repo_url_is_not_recorded(mlflow_uri):
    from edgeflow.tracking.run import _drop_local_repo_url

    client = MlflowClient(mlflow_uri)
    exp = client.create_experiment("t-repo-url")
    for url, kept in (
        ("/work/main", False),
        ("file:///srv/git/edgeflow", False),
        ("https://github.com/o/r", True),
    ):
        run = client.create_run(exp, tags={"mlflow.source.git.repoURL": url})
        _drop_local_repo_url(run.info.run_id)
        assert ("mlflow.source.git.repoURL" in client.get_run(run.info.run_id).data.tags) is kept, url


def test_select_records_the_trained_policies_it_judged_as_model_inputs(tmp_path, mlflow_uri):
    """select's inputs are train output folders (the policy in pretrained_model/): its run lists the
    policy LoggedModel the train run logged, found by content."""
    out = tmp_path / "artifacts" / "train" / "act"

    def train(cfg, ctx):
        folder = ctx.out_dir / "pretrained_model"
        folder.mkdir()
        write_json(folder / "config.json", {"type": "act", "chunk_size": 10, "n_action_steps": 10})
        (folder / "model.safetensors").write_bytes(b"weights")

    run_stage("train@act", {"k": 1}, train, out_dir=out, experiment="t-select-inputs")
    client = MlflowClient(mlflow_uri)
    train_run = client.get_run(read_json(out / "mlflow_run.json")["run_id"])
    policy_id = train_run.data.tags["edgeflow.model_id"]
    assert client.get_logged_model(policy_id).params == {
        "policy_type": "act",
        "chunk_size": "10",
        "n_action_steps": "10",
    }
    sel = tmp_path / "artifacts" / "select"
    run_stage(
        "select",
        {"k": 1},
        lambda c, ctx: None,
        out_dir=sel,
        inputs={"act": out},
        experiment="t-select-inputs",
    )
    sel_run = client.get_run(read_json(sel / "mlflow_run.json")["run_id"])
    assert [m.model_id for m in sel_run.inputs.model_inputs] == [policy_id]
