"""Bad input to the stages: one line, exit code 2, nothing written."""

from __future__ import annotations

import sys

import pytest

from tests.conftest import run_cmd


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["-m", "edgeflow.measure.stages.fidelity", "fp32"], "run 'dvc repro fidelity-golden' first"),
        (
            ["-m", "edgeflow.measure.stages.benchmark", "int8"],
            "no golden inputs; run 'dvc repro fidelity-golden' first",
        ),
        (
            ["-m", "edgeflow.measure.stages.fidelity", "int4"],
            "precision='int4' is not valid; valid: fp32, fp16, bf16, int8",
        ),
        (["-m", "edgeflow.measure.stages.feasibility"], "no benchmark.json; run 'dvc repro benchmark' first"),
        (
            ["-m", "edgeflow.measure.stages.fidelity_golden"],
            "export.json: missing; run the upstream stages first",
        ),
    ],
)
def test_missing_inputs_fail_with_one_line_and_write_nothing(project, argv, message):
    proc = run_cmd([sys.executable, *argv], cwd=project, check=False, env={"EDGEFLOW_TRACKING": "0"})
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if "error:" in ln]
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert not (project / "artifacts").exists() or not any(
        p.name in ("fidelity", "benchmark", "feasibility", "fidelity-golden")
        for p in (project / "artifacts").iterdir()
    )
