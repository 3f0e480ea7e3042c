"""`edgeflow deploy` end to end on the simulator (real CLI, real ORT), and its one-line errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from edgeflow.core.artifacts import write_json
from edgeflow.params.compose import compose_params

from .conftest import DIM

REPO = Path(__file__).resolve().parents[2]
EDGEFLOW = str(Path(sys.executable).parent / "edgeflow")


def _deploy(args, cwd, timeout=180):
    env = {**os.environ, "EDGEFLOW_TRACKING": "0"}
    return subprocess.run(
        [EDGEFLOW, "deploy", *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env
    )


@pytest.fixture
def deploy_dir(tmp_path, onnx_policy_path):
    # 10 fps over the 50 Hz physics (the loop's --rate-hz must be the task's record rate), 8 s of
    # world: a real-time loop stalled by a loaded host loses world time, not commands
    overrides = ["profile=smoke", "task.record_fps=10", "task.episode_length_s=8.0"]
    params = yaml.safe_load(compose_params(overrides, conf_dir=REPO / "conf"))
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    write_json(
        tmp_path / "artifacts" / "dataset" / "stats.json",
        {"action": {"min": [-3.0] * DIM, "max": [3.0] * DIM}},
    )
    return tmp_path


def test_help_speaks_to_a_robot_person():
    out = subprocess.run([EDGEFLOW, "deploy", "--help"], capture_output=True, text=True, timeout=60).stdout
    for words in (
        "--engine PATH",
        "--robot",
        "--episodes N",
        "--ensemble COEFF",
        "--on-late",
        "Ctrl-C",
        "lerobot-calibrate",
        "joint range",
        "holds",
    ):
        assert words in out, words


@pytest.mark.sim
def test_deploy_runs_episodes_on_the_sim_and_logs_each(deploy_dir, onnx_policy_path):
    proc = _deploy(
        [
            "--engine",
            str(onnx_policy_path),
            "--robot",
            "sim",
            "--episodes",
            "2",
            "--max-steps",
            "12",
            "--rate-hz",
            "10",
            "--ensemble",
            "0.01",
            "--log-dir",
            "logs",
            "--video",
        ],
        deploy_dir,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    episodes = [
        json.loads(line) for line in (deploy_dir / "logs" / "episodes.jsonl").read_text().splitlines()
    ]
    assert [e["episode"] for e in episodes] == [0, 1] and [e["seed"] for e in episodes] == [0, 1]
    for e in episodes:
        assert e["steps"] == 12 and e["stop_reason"] == "max_steps" and e["inferences"] >= 10, e
        assert {"achieved_rate_hz", "overruns", "worst_lateness_ms", "inference_ms_p50"} <= set(e)
    steps = [
        json.loads(line)
        for line in (deploy_dir / "logs" / "episode_001.steps.jsonl").read_text().splitlines()
    ]
    assert len(steps) == 12 and {s["source"] for s in steps} <= {"ensemble", "hold", "start"}
    meta = json.loads((deploy_dir / "logs" / "deploy.json").read_text())
    assert meta["control"]["temporal_ensemble_coeff"] == 0.01 and meta["control"]["n_action_steps"] == 1
    assert meta["registered_model"] is None  # a folder or file given directly, not a models:/ URI
    assert (deploy_dir / "logs" / "episode_000.mp4").stat().st_size > 1000
    assert "episode 2: max_steps after 12 steps" in proc.stderr
    assert meta["robot_closed"] == {"mode": "release", "after": "done"}  # a normal end: the normal close


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--engine", "nope/int8"], "no such policy"),
        (["--engine", "x.onnx", "--robot", "ur5"], "unknown robot target 'ur5'; known: sim, so101"),
        (["--engine", "x.onnx", "--stats", "missing.json"], "dataset statistics not found"),
        (["--engine", "x.onnx", "--ensemble", "0.01", "--n-action-steps", "5"], "temporal_ensemble_coeff"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(deploy_dir, onnx_policy_path, args, message):
    (deploy_dir / "x.onnx").write_bytes(onnx_policy_path.read_bytes())
    proc = _deploy([*args, "--log-dir", "logs"], deploy_dir)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("edgeflow: error:") and message in lines[0], lines
    assert not (deploy_dir / "logs").exists()


def test_an_unknown_registered_engine_is_one_line_exit_2(deploy_dir, tmp_path):
    db = f"sqlite:///{tmp_path / 'empty.db'}"
    env = {**os.environ, "EDGEFLOW_TRACKING": "0", "MLFLOW_TRACKING_URI": db}
    proc = subprocess.run(
        [EDGEFLOW, "deploy", "--engine", "models:/edgeflow-engine@deployed", "--log-dir", "logs"],
        cwd=deploy_dir,
        capture_output=True,
        text=True,
        timeout=180,
        env=env,
    )
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and ln.startswith("edgeflow: error:")]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-2000:]
    assert "no such registered model version" in lines[0] and "dvc repro report" in lines[0]
    assert not (deploy_dir / "logs").exists()


@pytest.fixture(scope="module")
def registered_engine(tmp_path_factory, _mlflow_store):
    """A real fp32 ONNX Runtime engine (small random ACT, the smoke task's camera and state size),
    logged by a run and registered in the session's SQLite store as t-deploy-engine @deployed."""
    import mlflow

    from edgeflow.engines.build import BuildEngineConfig, build_engine
    from edgeflow.tracking.models import log_model_folder, register_engine
    from edgeflow.tracking.run import ensure_experiment
    from tests.engines.conftest import export_small_act

    root = tmp_path_factory.mktemp("deploy_engine")
    onnx_path, export = export_small_act(root / "export")
    folder = root / "fp32"
    build_engine(onnx_path, "fp32", folder, export=export, cfg=BuildEngineConfig(backend="onnxruntime"))
    mlflow.set_tracking_uri(_mlflow_store)
    exp_id = ensure_experiment("t-deploy-registry")
    with mlflow.start_run(experiment_id=exp_id) as run:
        log_model_folder(folder, kind="engine", name="engine-fp32", run_id=run.info.run_id)
    return register_engine(
        folder,
        registered_name="t-deploy-engine",
        alias="deployed",
        tags={"precision": "fp32"},
        run_id=run.info.run_id,
        experiment_id=exp_id,
    )


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize("ref", ["@deployed", "/{version}"])
def test_deploy_a_registered_engine_records_what_it_resolved_to(deploy_dir, registered_engine, ref):
    """`edgeflow deploy --engine models:/...` through the CLI on the sim: deploy.json names the URI,
    the registered model, the version (and alias) it resolved to and the cached folder that ran."""
    from edgeflow.tracking.models import DIGEST_TAG

    uri = "models:/t-deploy-engine" + ref.format(version=registered_engine.version)
    cache = deploy_dir / "model-cache"
    env = {**os.environ, "EDGEFLOW_TRACKING": "0", "EDGEFLOW_MODEL_CACHE": str(cache)}
    proc = subprocess.run(
        [EDGEFLOW, "deploy", "--engine", uri, "--max-steps", "2", "--log-dir", "logs", "--quiet"],
        cwd=deploy_dir,
        capture_output=True,
        text=True,
        timeout=180,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    meta = json.loads((deploy_dir / "logs" / "deploy.json").read_text())
    # the download cache keys each version by its store and digest: <cache>/<key>/<name>/<version>
    folder = Path(meta["policy"])
    assert folder.parent.parent.parent == cache and meta["policy_kind"] == "engine"
    assert folder.parts[-2:] == ("t-deploy-engine", str(registered_engine.version))
    assert (folder / "engine.json").is_file()
    assert meta["registered_model"] == {
        "uri": uri,
        "name": "t-deploy-engine",
        "version": str(registered_engine.version),
        "alias": "deployed" if ref.startswith("@") else None,
        "digest": registered_engine.tags[DIGEST_TAG],
    }
    (episode,) = [
        json.loads(line) for line in (deploy_dir / "logs" / "episodes.jsonl").read_text().splitlines()
    ]
    assert episode["steps"] == 2 and episode["stop_reason"] == "max_steps"


def _deploy_until_ctrl_c(args, cwd):
    """Start deploy, wait until an episode is under way (its first steps ran), send SIGINT (Ctrl-C)."""
    env = {**os.environ, "EDGEFLOW_TRACKING": "0"}
    # A process started by a non-interactive shell may inherit SIGINT ignored: give the child the
    # default, so that Python installs its own Ctrl-C handler as in a terminal.
    proc = subprocess.Popen(
        [EDGEFLOW, "deploy", *args],
        cwd=cwd,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    lines = []
    for line in proc.stderr:
        lines.append(line)
        if "deploy: " in line and "logs in" in line:
            break
    # The sim starts at the episode's first observation; give it time to run a few ticks.
    time.sleep(5.0)
    proc.send_signal(signal.SIGINT)
    _, rest = proc.communicate(timeout=120)
    return proc.returncode, "".join(lines) + rest


@pytest.mark.sim
@pytest.mark.parametrize(("release_flag", "mode"), [([], "hold"), (["--release-on-stop"], "release")])
def test_ctrl_c_in_an_episode_closes_the_robot_holding_unless_release_on_stop(
    deploy_dir, onnx_policy_path, release_flag, mode
):
    rc, err = _deploy_until_ctrl_c(
        [
            "--engine",
            str(onnx_policy_path),
            "--robot",
            "sim",
            "--max-steps",
            "100000",
            "--rate-hz",
            "10",  # the task's record rate: its 8 s episode lasts 8 s of wall time, Ctrl-C comes inside it
            "--log-dir",
            "logs",
            "--quiet",
            *release_flag,
        ],
        deploy_dir,
    )
    assert rc == 130, err[-2000:]
    (episode,) = [
        json.loads(line) for line in (deploy_dir / "logs" / "episodes.jsonl").read_text().splitlines()
    ]
    assert episode["stop_reason"] == "interrupted" and episode["steps"] > 0  # stopped inside the episode
    meta = json.loads((deploy_dir / "logs" / "deploy.json").read_text())
    # The operator's stop holds like a fault (on the SO-101: torque on, the last goal kept); releasing
    # is the explicit --release-on-stop.
    assert meta["robot_closed"] == {"mode": mode, "after": "interrupted"}
    said = "holding (torque on, the last goal kept)" if mode == "hold" else "releasing it"
    assert f"closing the robot after the operator's stop: {said}" in err


def test_the_close_mode_holds_after_anything_but_a_normal_end():
    from edgeflow.control.deploy import close_mode

    assert close_mode("done") == "release" and close_mode("done", release_on_stop=True) == "release"
    assert (
        close_mode("interrupted") == "hold" and close_mode("interrupted", release_on_stop=True) == "release"
    )
    for ended in ("fault", "error"):  # --release-on-stop is about the operator's stop only
        assert close_mode(ended) == "hold" and close_mode(ended, release_on_stop=True) == "hold"
