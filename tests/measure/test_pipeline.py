"""The stages for real: a minimal copy of the pipeline (a stand-in upstream that 'trains' once, then
the real fidelity-golden → fidelity@p / benchmark@p → feasibility) through `dvc repro`, then a
2×2 sweep `dvc exp run --queue -S precision=… -S control.n_action_steps=…` + `dvc queue start`."""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import pytest
import yaml

from edgeflow.measure.results import BenchmarkResult, FeasibilityResult, FidelityResult
from tests.conftest import REPO, run_cmd

MINE = ("fidelity-golden", "fidelity", "benchmark", "feasibility")
UPSTREAM_OUTS = [
    "artifacts/collect",
    "artifacts/dataset",
    "artifacts/train",
    "artifacts/export-onnx",
    "artifacts/calibrate",
    "artifacts/build-engine",
]


def _minimal_pipeline(project: Path) -> None:
    real = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    stages = {
        "train": {
            "cmd": "python upstream_standin.py",
            "deps": ["upstream_standin.py"],
            "params": ["policy.act"],
            "outs": UPSTREAM_OUTS,
        }
    }
    stages.update({k: real[k] for k in MINE})
    full = yaml.safe_load((REPO / "dvc.yaml").read_text())
    # dvc exp show lists only the metrics files dvc.yaml declares.
    metrics = [m for m in full.get("metrics", []) if m.split("/")[1] in MINE]
    (project / "dvc.yaml").write_text(yaml.safe_dump({"stages": stages, "metrics": metrics}, sort_keys=False))
    shutil.copy(Path(__file__).with_name("upstream_standin.py"), project / "upstream_standin.py")


def _git(project: Path, *args: str) -> None:
    env = {
        "GIT_AUTHOR_NAME": "t",
        "GIT_AUTHOR_EMAIL": "t@t",
        "GIT_COMMITTER_NAME": "t",
        "GIT_COMMITTER_EMAIL": "t@t",
    }
    run_cmd(["git", *args], cwd=project, env=env)


@pytest.mark.slow
def test_stages_and_a_2x2_sweep_that_never_retrains(project, tmp_path, mlflow_uri):
    train_log = tmp_path / "train_runs.log"
    env = {"EDGEFLOW_TEST_TRAIN_LOG": str(train_log)}
    _minimal_pipeline(project)
    run_cmd(
        [str(Path(sys.executable).parent / "edgeflow"), "config", "compose", "profile=smoke"], cwd=project
    )
    _git(project, "add", "-A")
    _git(project, "commit", "-q", "-m", "minimal pipeline")

    run_cmd(["dvc", "repro"], cwd=project, env=env, timeout=1200)
    art = project / "artifacts"
    from edgeflow.engines.build import unsupported_engine

    # bf16 where this CPU runs it (AMX-BF16 / AVX512-BF16); elsewhere a recorded "not supported" result
    # that fidelity and benchmark carry through and feasibility lists, with nothing failing
    skipped = {"bf16"} if unsupported_engine("openvino", "bf16") is not None else set()
    for p in sorted(skipped):
        for stage in ("fidelity", "benchmark"):
            rec = json.loads((art / stage / p / "unsupported.json").read_text())
            assert rec["status"] == "unsupported" and rec["stage"] == stage and rec["precision"] == p
            assert rec["reason"] and isinstance(rec["cpu"]["flags"], list)
            assert not (art / stage / p / f"{stage}.json").exists()
    for p in ("fp32", "fp16", "bf16", "int8"):
        if p in skipped:
            continue
        fid = json.loads((art / "fidelity" / p / "fidelity.json").read_text())
        assert fid["frames"] == 4 and fid["output_shape"] == [10, 14] and len(fid["per_dim_max_pct"]) == 14
        bench = json.loads((art / "benchmark" / p / "benchmark.json").read_text())
        # The files the stages wrote read back as their typed results, unchanged.
        assert (
            BenchmarkResult.from_json(bench).to_json() == bench
            and FidelityResult.from_json(fid).to_json() == fid
        )
        res = bench["results"]
        # fp16/int8 also time the fp32 engine in the same run: compilation vs precision effect.
        assert set(res) == {"pytorch_fp32", f"engine_{p}"} | ({"engine_fp32"} if p != "fp32" else set())
        assert bench["effects"]["compilation_speedup"]["runs"] == 2
        if p != "fp32":
            assert bench["effects"]["precision_speedup_vs_fp32_engine"][f"engine_{p}"]["mean"] > 0
        eng = res[f"engine_{p}"]
        assert len(eng["latencies_ms"]) == 2 and eng["speedup_vs_eager"]["runs"] == 2
        assert eng["fraction_of_peak"] > 0 and eng["peak_rss_mb"] > 0 and eng["file_size_bytes"] > 0
        assert bench["peak"][p]["peak_gflops"] > 0 and bench["golden_sha256"] == eng["golden_sha256"]
        assert (art / "benchmark" / p / "metrics.json").is_file() and (
            art / "benchmark" / p / "manifest.json"
        ).is_file()
    # fp32 against the FP32 reference: only ORT-vs-PyTorch rounding.
    assert json.loads((art / "fidelity" / "fp32" / "fidelity.json").read_text())["worst_dim_max_pct"] < 1e-2
    data = json.loads((art / "feasibility" / "feasibility.json").read_text())
    feas = FeasibilityResult.from_json(data)
    assert feas.to_json() == data
    assert set(feas.extra.get("not_supported", {})) == skipped
    assert len(feas.rows) == (4 - len(skipped)) * 5 and {r.verdict for r in feas.rows} <= {
        "feasible",
        "needs quantization",
        "infeasible",
    }
    assert feas.deployed is not None and (feas.deployed.precision, feas.deployed.n_action_steps) == (
        "int8",
        10,
    )
    assert "| int8 | 1 |" in (art / "feasibility" / "feasibility.md").read_text()
    assert train_log.read_text().count("train ran") == 1

    # Nothing changed: a second repro runs nothing.
    out = run_cmd(["dvc", "repro"], cwd=project, env=env).stdout
    assert "didn't change, skipping" in out and "Running stage" not in out

    _git(project, "add", "dvc.lock")
    _git(project, "commit", "-q", "-m", "baseline")
    run_cmd(
        [
            "dvc",
            "exp",
            "run",
            "--queue",
            "-S",
            "profile=smoke",
            "-S",
            "precision=fp32,int8",
            "-S",
            "control.n_action_steps=1,10",
        ],
        cwd=project,
        env=env,
    )
    # Two workers, as README "Sweep points in parallel" measures (same results as one, less wall time).
    run_cmd(["dvc", "queue", "start", "-j", "2"], cwd=project, env=env)
    deadline = time.time() + 900
    while time.time() < deadline:
        status = run_cmd(["dvc", "queue", "status"], cwd=project, env=env).stdout
        if "Queued" not in status and "Running" not in status:
            break
        time.sleep(2)
    assert "Failed" not in status, (
        status + run_cmd(["dvc", "queue", "logs", status.split()[-1]], cwd=project, check=False).stdout
    )
    shown = json.loads(run_cmd(["dvc", "exp", "show", "--json"], cwd=project, env=env).stdout)
    points = {}
    for rev in shown:
        for exp in rev.get("experiments") or []:
            data = exp["revs"][0]["data"]
            params = data["params"]["params.yaml"]["data"]
            feas_m = data["metrics"]["artifacts/feasibility/headline.json"]["data"]["feasibility"]
            points[(params["precision"]["name"], params["feasibility"]["n_action_steps"])] = feas_m[
                "duty_cycle"
            ]
    assert set(points) == {("fp32", 1), ("fp32", 10), ("int8", 1), ("int8", 10)}, shown
    # Each point's feasibility ran at its own n_action_steps: one inference per n steps.
    for p in ("fp32", "int8"):
        assert points[(p, 1)] == pytest.approx(10 * points[(p, 10)], rel=1e-6), points
    # The table a person reads: only what the sweep changed, at its natural width (no pager squeeze).
    table = run_cmd(
        ["dvc", "exp", "show", "--only-changed", "--no-pager"], cwd=project, env={**env, "COLUMNS": "1024"}
    ).stdout
    (tmp_path / "exp_show.txt").write_text(table)
    width = max(len(line.rstrip()) for line in table.splitlines())
    # 224 measured with feasibility.deployed.* keys (18 characters longer than now; the shorter table is not
    # measured yet); 53 of it are feasibility.precision / .n_action_steps, copies of the swept params.
    assert width <= 215 and "…" not in table, table
    # Training ran once for the baseline, never for a sweep point.
    assert train_log.read_text().count("train ran") == 1

    import mlflow

    runs = mlflow.search_runs(
        experiment_names=["edgeflow"], filter_string="tags.stage = 'feasibility'", output_format="list"
    )
    exps = {r.data.tags.get("dvc_experiment") for r in runs if r.data.tags.get("dvc_experiment")}
    assert len(exps) >= 4, [r.data.tags for r in runs]
