"""`edgeflow bench control` writes its JSON per (precision, mode) cell from the real loop on the sim."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from edgeflow.params.compose import compose_params

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.sim
def test_bench_control_with_the_mlp_standin_reports_every_mode(tmp_path):
    # the loop runs at the task's record rate: 10 fps (over the 50 Hz physics) leaves each tick 100 ms
    params = yaml.safe_load(compose_params(["profile=smoke", "task.record_fps=10"], conf_dir=REPO / "conf"))
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    edgeflow = str(Path(sys.executable).parent / "edgeflow")
    proc = subprocess.run(
        [
            edgeflow,
            "bench",
            "control",
            "--standin",
            "mlp",
            "--precisions",
            "fp32",
            "--steps",
            "12",
            "--out",
            "out",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=180,
        env={**os.environ, "EDGEFLOW_TRACKING": "0"},
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads((tmp_path / "out" / "control.json").read_text())
    assert report["policy_source"].startswith("standin: small ONNX MLP")
    assert "wide open" in report["limits"]  # no dataset statistics here, and it says so
    cells = {c["mode"]: c for c in report["cells"]}
    assert set(cells) == {"chunk", "ensemble"}
    assert cells["ensemble"]["n_action_steps"] == 1 and cells["ensemble"]["inferences"] >= 11
    chunk = cells["chunk"]["chunk_size"]
    assert cells["chunk"]["n_action_steps"] == chunk and cells["chunk"]["inferences"] == -(-12 // chunk)
    for c in cells.values():
        assert (
            c["steps"] == 12 and c["achieved_rate_hz"] > 0 and set(c["met"]) == {"achieved_rate", "overruns"}
        )
    assert "| fp32 | ensemble | 1 |" in (tmp_path / "out" / "control.md").read_text()


def test_bench_control_without_engines_fails_in_one_line(tmp_path):
    params = yaml.safe_load(compose_params(["profile=smoke"], conf_dir=REPO / "conf"))
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    proc = subprocess.run(
        [sys.executable, "-m", "edgeflow.control.bench", "--out", "out"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--standin act|mlp" in lines[0] and not (tmp_path / "out").exists()
