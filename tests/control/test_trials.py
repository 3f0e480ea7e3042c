"""The eval stage: seeded interleaved schedule, and the stage on the smoke profile producing the trial
table with intervals (real sim, real ONNX Runtime, real MLflow). The Wilson interval and the exact
McNemar test: tests/evaluation/test_stats.py."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import yaml

from edgeflow.control.policies import build_mlp_policy_onnx
from edgeflow.control.results import ConditionSummary, EvalSummary
from edgeflow.control.stats import interleaved_schedule
from edgeflow.control.trials import EvalStageConfig, eval_stage
from edgeflow.core.artifacts import read_json, verify_manifest, write_json
from edgeflow.core.config import load_stage_config
from edgeflow.params.compose import compose_params

from .conftest import DIM

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_schedule_is_seeded_blocked_and_covers_every_trial():
    trials = {"a": 3, "b": 3, "c": 1}
    s1, s2 = interleaved_schedule(trials, 7), interleaved_schedule(trials, 7)
    assert s1 == s2  # same seed, same schedule
    assert sorted(s1) == [("a", 0), ("a", 1), ("a", 2), ("b", 0), ("b", 1), ("b", 2), ("c", 0)]
    # randomized blocks: trial i of every condition runs before trial i+1 of any
    assert [i for _, i in s1] == [0, 0, 0, 1, 1, 2, 2]
    orders = {tuple(c for c, _ in interleaved_schedule({"a": 4, "b": 4}, seed)) for seed in range(20)}
    assert len(orders) > 1  # the seed changes the order


@pytest.fixture
def smoke_params(tmp_path):
    """The smoke profile's params with two small ONNX policies as conditions and a stats file."""
    params = yaml.safe_load(compose_params(["profile=smoke"], conf_dir=os.path.join(REPO, "conf")))
    pols = {}
    for name, scale in (("mlp_a", 0.05), ("mlp_b", 0.2)):
        pols[name] = str(
            build_mlp_policy_onnx(
                tmp_path / f"{name}.onnx",
                state_dim=DIM,
                action_dim=DIM,
                chunk_size=10,
                image_key="observation.images.top",
                image_hw=(48, 64),
                scale=scale,
            )
        )
    write_json(tmp_path / "stats.json", {"action": {"min": [-3.0] * DIM, "max": [3.0] * DIM}})
    params["eval"]["conditions"] = {
        "mlp_a": {"policy": pols["mlp_a"], "trials": 3},
        # its own deploy-time chunking: 5 of its 10 actions per inference
        "mlp_b": {"policy": pols["mlp_b"], "trials": 2, "n_action_steps": 5},
    }
    params["control"]["safety"]["stats_path"] = str(tmp_path / "stats.json")
    params["paths"]["artifacts"] = str(tmp_path / "artifacts")
    # inference lands in its own tick on the simulated clock (a fixed latency of 0): the trials do not
    # depend on this host's load, which the default (measured) charges each call
    # (the default, measured, charges each call its compute time, which a loaded host stretches)
    params["eval"]["latency"]["model"] = "fixed"
    params["eval"]["latency"]["fixed_ms"] = 0.0
    return params


@pytest.mark.sim
@pytest.mark.slow
def test_eval_stage_on_the_smoke_profile_writes_the_trial_table_with_intervals(
    smoke_params, tmp_path, mlflow_uri
):
    cfg = load_stage_config(EvalStageConfig, smoke_params)
    assert cfg.control.rate_hz == 50.0 and cfg.eval.max_steps == 20 and cfg.eval.clock == "sim"
    out = eval_stage(cfg)
    assert out == tmp_path / "artifacts" / "eval" and not verify_manifest(out)
    trials = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    assert len(trials) == 5 and [t["order"] for t in trials] == list(range(5))
    # paired: trial i of both conditions started from the same seed; blocked schedule
    seeds = {(t["condition"], t["trial"]): t["seed"] for t in trials}
    assert seeds[("mlp_a", 0)] == seeds[("mlp_b", 0)] == 100000 and seeds[("mlp_a", 2)] == 100002
    assert [t["trial"] for t in trials] == [0, 0, 1, 1, 2]
    for t in trials:
        assert t["steps"] == 20 and t["stop_reason"] == "max_steps" and t["success"] is False
        # chunk 10 and 20 commands: 2 inferences; mlp_b executes 5 per chunk: 4
        assert t["achieved_rate_hz"] > 0 and t["inferences"] == {"mlp_a": 2, "mlp_b": 4}[t["condition"]]
        assert t["n_action_steps"] == {"mlp_a": 10, "mlp_b": 5}[t["condition"]] and t["ensemble"] is False
        assert t["duty_cycle"] == 0.0  # no latency charged: the loop never waits for a chunk
        # a random MLP never lifts the cube: the privileged state says so
        assert (t["outcome"], t["max_reward"]) == ("never_grasped", 0.0) and abs(t["final_lift_m"]) < 0.01
    data = read_json(out / "summary.json")
    summary = EvalSummary.from_json(data)
    assert summary.to_json() == data and summary.control is not None and summary.control.rate_hz == 50.0
    a = summary.conditions["mlp_a"]
    assert (a.trials, a.successes, a.ci95_low) == (3, 0, 0.0) and a.ci95_high == pytest.approx(
        0.5615, abs=1e-3
    )
    assert ConditionSummary.from_json(read_json(out / "mlp_a" / "summary.json")) == a
    (pair,) = summary.paired_mcnemar
    assert (pair["a"], pair["b"], pair["pairs"], pair["p_value"]) == ("mlp_a", "mlp_b", 2, 1.0)
    table = (out / "table.md").read_text()
    assert (
        "| mlp_a | 10 | 3 | 0 | 0.00 | [0.00, 0.56] |" in table
        and "| mlp_b | 5 | 2 | 0 | 0.00 | [0.00, 0.66] |" in table
    )
    assert a.outcomes is not None and a.outcomes["never_grasped"] == 3 and sum(a.outcomes.values()) == 3
    assert "| mlp_a | 0 | 0 | 0 | 3 | 0 | 0 |" in table  # success … timeout columns
    assert (out / "mlp_a" / "summary.json").is_file() and len(
        (out / "mlp_b" / "trials.jsonl").read_text().splitlines()
    ) == 2
    videos = sorted(p.name for p in out.rglob("*.mp4"))
    assert videos == ["trial000_seed100000.mp4", "trial000_seed100000.mp4"]
    assert (out / "mlp_a" / "videos" / "trial000_seed100000.mp4").stat().st_size > 1000
    metrics = read_json(out / "metrics.json")
    assert metrics["eval"]["mlp_b"]["trials"] == 2.0
    # one MLflow run per condition, children of the stage's run
    from mlflow import MlflowClient

    client = MlflowClient(mlflow_uri)
    parent = read_json(out / "mlflow_run.json")["run_id"]
    runs = client.search_runs(
        [client.get_run(parent).info.experiment_id], filter_string=f"tags.`mlflow.parentRunId` = '{parent}'"
    )
    assert sorted(r.info.run_name for r in runs) == ["eval@mlp_a", "eval@mlp_b"]
    assert {r.data.metrics["eval.ci95_high"] for r in runs} == {
        a.ci95_high,
        summary.conditions["mlp_b"].ci95_high,
    }


@pytest.mark.sim
@pytest.mark.slow
def test_eval_grid_runs_paired_cells_on_simulated_time_with_their_latencies(smoke_params, tmp_path):
    pol = smoke_params["eval"]["conditions"]["mlp_a"]["policy"]
    smoke_params["eval"]["conditions"] = {"mlp_a": {"policy": pol, "trials": 2}}
    smoke_params["eval"]["videos_per_condition"] = 0
    smoke_params["eval"]["grid"].update(
        policies={"fp32": pol}, latency_ms=[0, 40], paper=True, n_action_steps=[1, 5], trials=2
    )
    cfg = load_stage_config(EvalStageConfig, smoke_params)
    grid = sorted(c for c in cfg.eval.conditions if c.startswith("grid_"))
    assert grid == [f"grid_fp32_{lat}_{n}" for lat in ("l0", "l40", "paper") for n in ("5", "te")]
    out = eval_stage(cfg)
    trials = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    by = {(t["condition"], t["trial"]): t for t in trials}
    assert len(trials) == 2 * 7 and all(t["clock"] == "sim" for t in trials)
    # paired: trial 1 of every cell starts from the same seed
    assert {t["seed"] for t in trials if t["trial"] == 1} == {100_001}
    # 40 ms = 2 periods at 50 Hz: every chunk lands two ticks late; at 0 ms none is late
    assert by[("grid_fp32_l40_5", 0)]["inference_ms_p50"] == pytest.approx(40.0)
    assert by[("grid_fp32_l40_5", 0)]["late_chunks"] == by[("grid_fp32_l40_5", 0)]["inferences"] > 0
    assert by[("grid_fp32_l0_5", 0)]["late_chunks"] == 0 and by[("grid_fp32_l0_5", 0)]["start_steps"] == 0
    assert by[("grid_fp32_l40_5", 0)]["start_steps"] == 2
    assert by[("grid_fp32_paper_te", 0)]["latency_model"].startswith("paper orin_nano fp32")
    assert by[("grid_fp32_l40_te", 1)]["ensemble"] is True
    # the same seed and latency model give the same trial on a second run
    again = eval_stage(cfg)
    rerun = [json.loads(line) for line in (again / "trials.jsonl").read_text().splitlines()]
    keys = (
        "condition",
        "seed",
        "steps",
        "inferences",
        "late_chunks",
        "held_steps",
        "max_reward",
        "final_lift_m",
    )
    assert [{k: t[k] for k in keys} for t in rerun] == [{k: t[k] for k in keys} for t in trials]


def test_a_missing_policy_is_one_line_exit_2_and_nothing_written(smoke_params, tmp_path):
    smoke_params["eval"]["conditions"]["mlp_b"]["policy"] = str(
        tmp_path / "artifacts" / "build-engine" / "int8"
    )
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(smoke_params))
    proc = subprocess.run(
        [sys.executable, "-m", "edgeflow.control.stages.eval", "--params", str(tmp_path / "params.yaml")],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        env={**os.environ, "EDGEFLOW_TRACKING": "0"},
    )
    assert proc.returncode == 2, proc.stderr
    err = [ln for ln in proc.stderr.splitlines() if "error" in ln]
    assert len(err) == 1 and "eval.conditions.mlp_b" in err[0] and "no such policy" in err[0]
    assert not (tmp_path / "artifacts" / "eval").exists()


def test_condition_chunking_and_lerobot_client_settings_are_checked_at_load():
    from edgeflow.control.config import ControlConfig
    from edgeflow.control.trials import ConditionConfig, EvalConfig

    with pytest.raises(ValueError, match="temporal_ensemble_coeff needs n_action_steps: 1"):
        ConditionConfig(policy="p", trials=1, n_action_steps=10, temporal_ensemble_coeff=0.01)
    with pytest.raises(ValueError, match="n_action_steps must be"):
        ConditionConfig(policy="p", trials=1, n_action_steps=0)
    te = ConditionConfig(policy="p", trials=1, n_action_steps=1, temporal_ensemble_coeff=0.01)
    base = ControlConfig(n_action_steps=None)
    assert te.control(base).ensembling and te.control(base).n_action_steps == 1
    assert ConditionConfig(policy="p", trials=1).control(base) is base
    with pytest.raises(ValueError, match="lerobot_client_condition 'nope' is not a condition; valid: a"):
        EvalConfig(
            conditions={"a": ConditionConfig("p", 1)},
            lerobot_client_episodes=5,
            lerobot_client_condition="nope",
        )


@pytest.mark.sim
def test_eval_refuses_a_changed_policy_in_one_line_and_keeps_its_previous_output(smoke_params, tmp_path):
    """eval verifies every condition's policy in its own process before any trial (its workers load it
    again): a changed byte stops the stage with one line naming the file, the previous output kept;
    a clean run's manifest records what it loaded."""
    import shutil

    from edgeflow.core.artifacts import sha256_file, stage_output
    from tests.core.test_integrity import flip_a_weight_byte

    # The policy under a stage manifest, as a stage writes it.
    made = tmp_path / "policy"
    with stage_output(made, stage="build-engine@mlp") as tmp:
        shutil.copy2(smoke_params["eval"]["conditions"]["mlp_a"]["policy"], tmp / "model.onnx")
    policy = made / "model.onnx"
    smoke_params["eval"]["conditions"] = {"mlp_a": {"policy": str(policy), "trials": 2}}
    # Two spawned workers: the stage's manifest must still record what they loaded.
    smoke_params["eval"].update(videos_per_condition=0, workers=2)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(smoke_params))
    cmd = [sys.executable, "-m", "edgeflow.control.stages.eval", "--params", str(tmp_path / "params.yaml")]
    env = {**os.environ, "EDGEFLOW_TRACKING": "0"}
    ok = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    assert ok.returncode == 0, ok.stderr
    out = tmp_path / "artifacts" / "eval"
    loaded = read_json(out / "manifest.json")["loaded"]
    assert loaded and all(r["verified"] for r in loaded)
    assert loaded[0]["sha256"]["model.onnx"] == sha256_file(policy)
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    flip_a_weight_byte(policy)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    err = [ln for ln in proc.stderr.splitlines() if "error" in ln]
    assert proc.returncode == 2 and len(err) == 1, proc.stderr
    assert f"{policy}: does not match the sha256" in err[0]
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
