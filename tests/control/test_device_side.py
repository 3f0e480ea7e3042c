"""The control package is device side: no torch/lerobot/mlflow at import, and the loop runs on the
device's Python 3.10 (numpy + onnxruntime only) with a real ONNX policy."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.conftest import REPO

DEVICE_PY = REPO / ".venv-device" / "venv" / "bin" / "python"
MODULES = [
    "edgeflow.control",
    "edgeflow.control.loop",
    "edgeflow.control.ensemble",
    "edgeflow.control.safety",
    "edgeflow.control.robots",
    "edgeflow.control.robots.sim",
    "edgeflow.control.robots.so101",
    "edgeflow.control.policies",
    "edgeflow.control.deploy",
    "edgeflow.control.trials",
    "edgeflow.control.results",
    "edgeflow.control.bench",
    "edgeflow.control.stats",
    "edgeflow.cli",
]

# A loop of 15 ticks at 50 Hz with a real ONNX policy on a robot made of a numpy joint integrator
# (the device venv has no simulator): enough to run every line of the tick on Python 3.10.
SCRIPT = r"""
import json, sys
import numpy as np
from edgeflow.control.config import ControlConfig
from edgeflow.control.loop import ControlLoop
from edgeflow.control.policies import build_mlp_policy_onnx, load_policy
from edgeflow.control.robots.base import ActResult, RobotObservation, now_s
from edgeflow.control.safety import SafetyFilter, limits_from_stats

class Integrator:
    name, state_dim, action_dim, cameras = "integrator", 6, 6, []
    def start_episode(self, seed): self.q = np.zeros(6, np.float32)
    def observe(self): return RobotObservation(obs={"observation.state": self.q.copy()})
    def act(self, a): self.q += 0.5 * (np.asarray(a, np.float32) - self.q); return ActResult()
    def hold(self): pass
    def close(self): pass

if __name__ == "__main__":
    path = build_mlp_policy_onnx(sys.argv[1], state_dim=6, action_dim=6, chunk_size=8)
    cfg = ControlConfig(rate_hz=50, n_action_steps=1, temporal_ensemble_coeff=0.01)
    lim = limits_from_stats({"action": {"min": [-1] * 6, "max": [1] * 6}}, cfg.safety, rate_hz=cfg.rate_hz)
    with ControlLoop(load_policy(path), cfg, SafetyFilter(lim)) as loop:
        res = loop.run_episode(Integrator(), max_steps=15, seed=0)
    # The lockstep loop (the evaluation harness's runner): one on-time inference per tick.
    with ControlLoop.lockstep(load_policy(path), rate_hz=50, n_action_steps=1, temporal_ensemble_coeff=0.01) as loop:
        lock = loop.run_episode(Integrator(), max_steps=15, seed=0)
    print(json.dumps({"python": sys.version_info[:2], "heavy": sorted(m for m in ("torch", "lerobot", "mlflow")
                      if m in sys.modules), "steps": res.n_steps, "reason": res.stop_reason,
                      "inferences": res.summary()["inferences"],
                      "lockstep": [lock.n_steps, lock.stop_reason, lock.summary()["inferences"],
                                   lock.summary()["overruns"]]}))
"""


def test_importing_the_control_package_pulls_no_torch_lerobot_or_mlflow():
    code = (
        "import sys; "
        + "; ".join(f"import {m}" for m in MODULES)
        + "; print([m for m in ('torch', 'lerobot', 'mlflow', 'mujoco') if m in sys.modules])"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip() == "[]", out.stdout


@pytest.mark.skipif(not DEVICE_PY.exists(), reason="no device venv (make device-env)")
def test_the_loop_runs_on_the_devices_python_310(tmp_path):
    (tmp_path / "device_side.py").write_text(SCRIPT)
    proc = subprocess.run(
        [str(DEVICE_PY), str(tmp_path / "device_side.py"), str(tmp_path / "p.onnx")],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(REPO / "src")},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert {k: out[k] for k in ("python", "heavy", "steps", "reason")} == {
        "python": [3, 10],
        "heavy": [],
        "steps": 15,
        "reason": "max_steps",
    }
    assert 5 <= out["inferences"] <= 15  # one per tick unless the shared machine made one late
    assert out["lockstep"] == [15, "max_steps", 15, 0]
