"""The device half on the device's Python (3.10, numpy + onnxruntime, no torch): golden data saved on
the host, compared and timed there — the way Polygraphy saves outputs on one machine and loads them
on another."""

from __future__ import annotations

import json
import os
import subprocess

import pytest

from tests.conftest import REPO
from tests.measure import tiny

DEVICE_PY = REPO / ".venv-device" / "venv" / "bin" / "python"

SCRIPT = r"""
import json, sys
from edgeflow.measure.feasibility import feasibility_table
from edgeflow.measure.fidelity import engine_fidelity, load_golden
from edgeflow.measure.flops import graph_flops
from edgeflow.measure.peak import measure_peak
from edgeflow.measure.timing import Candidate, Protocol, measure_candidates
from edgeflow.engines import load_engine_policy

if __name__ == "__main__":
    engines, golden_dir = sys.argv[1], sys.argv[2]
    g = load_golden(golden_dir)
    fid = engine_fidelity(load_engine_policy(f"{engines}/int8"), g, 5.0)
    res = measure_candidates([Candidate("int8", "edgeflow.engines:load_engine_policy", (f"{engines}/int8",))],
                             golden_dir, Protocol(warmup_iters=2, min_duration_s=0.1, min_iters=3, repeats=2),
                             progress=False)
    lat = [x for r in res["int8"]["latencies_ms"] for x in r]
    rows = feasibility_table({"int8": lat}, control_rate_hz=10, n_action_steps_grid=[1, 10])
    print(json.dumps({"python": sys.version_info[:2], "torch": "torch" in sys.modules,
                      "fid": fid["worst_dim_max_pct"], "sha": res["int8"]["golden_sha256"], "golden": g.sha256,
                      "flops": graph_flops(f"{engines}/int8/model.onnx")["total_flops"],
                      "peak": measure_peak("int8", sizes=[64], min_duration_s=0.05)["peak_gflops"],
                      "verdicts": [r["verdict"] for r in rows]}))
"""


@pytest.mark.skipif(not DEVICE_PY.exists(), reason="no device venv (make device-env)")
def test_fidelity_and_timing_run_on_python_310_without_torch(tmp_path):
    engines = tiny.make_engines(tmp_path / "engines", precisions=("fp32", "int8"))
    golden = tiny.make_golden(tmp_path / "golden", engines["fp32"])
    (tmp_path / "device_side.py").write_text(SCRIPT)
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}  # this tree's code on the device's interpreter
    proc = subprocess.run(
        [str(DEVICE_PY), str(tmp_path / "device_side.py"), str(tmp_path / "engines"), str(golden)],
        capture_output=True,
        text=True,
        env=env,
        timeout=180,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["python"] == [3, 10] and out["torch"] is False
    assert out["sha"] == out["golden"] and out["flops"] == tiny.expected_flops()
    assert out["fid"] > 0 and out["peak"] > 0 and out["verdicts"] == ["feasible", "feasible"]
