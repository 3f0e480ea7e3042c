"""The collect stage: a real LeRobotDataset from the real simulator, MLflow run, bad inputs."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from edgeflow.core.config import load_stage_config
from edgeflow.core.errors import DataError
from edgeflow.data.collect import collect_sim, collect_stage
from edgeflow.data.config import CollectStageConfig
from edgeflow.data.teleop import HardwareMissingError, build_record_config
from edgeflow.params.compose import compose_params

from .conftest import collect_cfg

REPO = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.sim


def test_stage_writes_a_lerobot_dataset_metrics_and_an_mlflow_run(tmp_path, monkeypatch, mlflow_uri):
    from mlflow.tracking import MlflowClient

    monkeypatch.chdir(tmp_path)
    cfg = collect_cfg(tmp_path / "artifacts", episodes=2)
    out = collect_stage(cfg)
    info = json.loads((out / "dataset/meta/info.json").read_text())
    assert info["total_episodes"] == 2 and info["total_frames"] == 20 and info["fps"] == 50
    assert info["features"]["observation.state"]["shape"] == [14]
    assert info["features"]["observation.images.top"]["shape"] == [24, 32, 3]
    metrics = json.loads((out / "metrics.json").read_text())["collect"]
    assert metrics["episodes"] == 2 and metrics["frames"] == 20 and metrics["frames_per_s"] > 0
    assert 0.0 <= metrics["expert_success_rate"] <= 1.0
    attempts = json.loads((out / "attempts.json").read_text())
    assert [a["episode_index"] for a in attempts["attempts"]] == [0, 1]
    assert attempts["render"] == {"shadows": False, "multisample": False, "shadow_size_px": 1024}
    assert "dataset/meta/info.json" in json.loads((out / "manifest.json").read_text())["files"]
    run_id = json.loads((out / "mlflow_run.json").read_text())["run_id"]
    run = MlflowClient(mlflow_uri).get_run(run_id)
    assert run.data.tags["stage"] == "collect" and run.data.tags["task"] == "sim_transfer_cube"
    assert run.data.tags["render.shadows"] == "False"
    assert run.data.metrics["collect.frames"] == 20


def test_parallel_workers_record_the_same_episodes_in_the_same_order(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    one.mkdir(), two.mkdir()
    collect_sim(collect_cfg(tmp_path, episodes=2), one)
    cfg2 = collect_cfg(tmp_path, episodes=2)
    collect_sim(dataclasses.replace(cfg2, collect=dataclasses.replace(cfg2.collect, workers=2)), two)
    seeds = [
        [a["seed"] for a in json.loads((d / "attempts.json").read_text())["attempts"]] for d in (one, two)
    ]
    assert seeds[0] == seeds[1]
    data = [pq.read_table(d / "dataset/data/chunk-000/file-000.parquet").to_pydict() for d in (one, two)]
    np.testing.assert_array_equal(
        np.asarray(data[0]["observation.state"]), np.asarray(data[1]["observation.state"])
    )
    assert data[0]["observation.images.top"] == data[1]["observation.images.top"]


def test_too_few_successes_is_one_line_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = collect_cfg(tmp_path / "artifacts", episodes=1)  # 0.2 s: far too short for the 8 s plan
    cfg = dataclasses.replace(
        cfg, collect=dataclasses.replace(cfg.collect, keep_failed=False, max_attempts_per_episode=1)
    )
    with pytest.raises(DataError) as exc:
        collect_stage(cfg)
    assert "only 0 of 1 episodes succeeded in 1 attempts" in str(exc.value) and "\n" not in str(exc.value)
    assert not (tmp_path / "artifacts" / "collect").exists()


def _smoke_params(tmp_path: Path, edit) -> Path:
    params = yaml.safe_load(compose_params(["profile=smoke"], conf_dir=REPO / "conf"))
    params["paths"]["artifacts"] = str(tmp_path / "artifacts")
    edit(params)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    return path


def _set(keys: str, value):
    def edit(params):
        node = params
        *head, last = keys.split(".")
        for k in head:
            node = node[k]
        node[last] = value

    return edit


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (_set("collect.workers", 0), "collect: workers must be > 0, got 0"),
        (_set("collect.render.shadow_size_px", 1000), "shadow_size_px must be a power of two"),
        (_set("collect.episodez", 3), "collect.episodez: unknown key; valid keys: episodes,"),
        (_set("collect.keep_failed", "yes"), "collect.keep_failed: expected true or false"),
        (_set("task.env_id", "gym_aloha/AlohaNope-v0"), "unknown simulator task 'gym_aloha/AlohaNope-v0'"),
        (_set("task.cameras", ["top", "nose"]), "camera 'nose' is not in the simulator's model"),
    ],
)
def test_bad_params_exit_2_with_one_line_and_no_output(tmp_path, edit, message):
    params = _smoke_params(tmp_path, edit)
    proc = subprocess.run(
        [sys.executable, "-m", "edgeflow.data.stages.collect", "--params", str(params)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
        env={**__import__("os").environ, "EDGEFLOW_TRACKING": "0"},
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("collect: error:")]
    assert len(errors) == 1 and message in errors[0], proc.stderr[-2000:]
    assert not (tmp_path / "artifacts" / "collect").exists()


def _so101_cfg() -> CollectStageConfig:
    params = yaml.safe_load(compose_params(["task=so101_beanbag", "profile=paper"], conf_dir=REPO / "conf"))
    return load_stage_config(CollectStageConfig, params)


def test_so101_record_config_is_lerobots_bimanual_pair_with_the_tasks_cameras(tmp_path):
    rc = build_record_config(_so101_cfg(), tmp_path / "ds")
    assert type(rc.robot).__name__ == "BiSOFollowerConfig" and type(rc.teleop).__name__ == "BiSOLeaderConfig"
    assert (
        rc.robot.left_arm_config.port == "/dev/ttyACM0" and rc.teleop.right_arm_config.port == "/dev/ttyACM3"
    )
    assert sorted(rc.robot.cameras) == ["head", "left_wrist", "right_wrist"]
    assert rc.robot.cameras["head"].width == 640 and rc.robot.cameras["head"].fps == 10
    assert rc.dataset.fps == 10 and rc.dataset.push_to_hub is False and rc.dataset.root == tmp_path / "ds"


def test_so101_without_ports_is_one_line_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = _so101_cfg()
    cfg = dataclasses.replace(
        cfg, paths=dataclasses.replace(cfg.paths, artifacts=str(tmp_path / "artifacts"))
    )
    with pytest.raises(HardwareMissingError) as exc:
        collect_stage(cfg)
    assert str(exc.value).startswith("task.extra.left_follower_port=/dev/ttyACM0: no such serial port")
    assert "\n" not in str(exc.value) and not (tmp_path / "artifacts" / "collect").exists()
