"""The real device-bound stages through the loopback device: `dvc repro` of build-engine@fp32 and
benchmark@fp32 (smoke profile) run locally, then on the Python 3.10 device venv; the device's engine
gives the same actions as the local one and the benchmark reports the same protocol."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from edgeflow.core.artifacts import read_json, verify_manifest
from tests.conftest import REPO, VENV_BIN, copy_project, run_cmd
from tests.remote.conftest import device_section

pytestmark = [pytest.mark.sshd, pytest.mark.slow]

STAGES = ("build-engine", "benchmark")

UPSTREAM = """
from pathlib import Path
from edgeflow.measure.acceptance import build_all
from edgeflow.export.sizes import ModelSize
art = Path("artifacts")
build_all(art / ".upstream", ModelSize(24, 32, 32, 64, 5, 14), frames=3, calib_samples=2, seed=0,
          layout={"checkpoint": art / "train" / "act" / "pretrained_model", "export": art / "export-onnx",
                  "calibrate": art / "calibrate", "engines": art / ".upstream" / "engines",
                  "golden": art / "fidelity-golden"})
"""


def _project(tmp_path: Path) -> Path:
    proj = copy_project(tmp_path / "proj")
    real = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    stages = {}
    for name in STAGES:
        block = dict(real[name])
        block["matrix"] = {"precision": ["fp32"]}
        # Where a stage ran is part of what it measured: a device change must rerun it (and not be
        # restored from the run cache).
        if "device" not in block["params"]:
            block["params"] = [*block["params"], "device"]
        stages[name] = block
    (proj / "dvc.yaml").write_text(yaml.safe_dump({"stages": stages}, sort_keys=False))
    run_cmd(
        [str(VENV_BIN / "edgeflow"), "config", "compose", "profile=smoke", "benchmark.baseline=none"],
        cwd=proj,
    )
    run_cmd([sys.executable, "-c", UPSTREAM], cwd=proj, timeout=600)
    shutil.rmtree(proj / "artifacts" / ".upstream", ignore_errors=True)
    return proj


def _set_device(proj: Path, device: dict) -> None:
    params = yaml.safe_load((proj / "params.yaml").read_text())
    params["device"] = device
    (proj / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))


def test_build_engine_and_benchmark_on_the_device_match_a_local_run(
    tmp_path, sshd, device_venv, device_python
):
    proj = _project(tmp_path)
    env = {"EDGEFLOW_TRACKING": "0"}
    run_cmd([str(VENV_BIN / "dvc"), "repro"], cwd=proj, env=env, timeout=600)
    local = {s: proj / "artifacts" / s / "fp32" for s in STAGES}
    saved = tmp_path / "local"
    for s, d in local.items():
        shutil.copytree(d, saved / s)
        shutil.rmtree(d)
    _set_device(proj, device_section(sshd, tmp_path / "device-work", device_venv, device_python))
    proc = run_cmd([str(VENV_BIN / "dvc"), "repro"], cwd=proj, env=env, timeout=600)
    log = proc.stdout + proc.stderr
    assert "running build-engine@fp32 on device edgeflow-test-device" in log
    assert "running benchmark@fp32 on device edgeflow-test-device" in log
    for s in STAGES:
        remote = proj / "artifacts" / s / "fp32"
        assert verify_manifest(remote) == []
        manifest = read_json(remote / "manifest.json")
        assert manifest["versions"]["python"] == "3.10.13" and "torch" not in manifest["versions"]
        assert sorted(p.name for p in remote.iterdir()) == sorted(p.name for p in (saved / s).iterdir())
    # Same engine behaviour: identical actions for identical observations.
    from edgeflow.engines import load_engine_policy

    here = load_engine_policy(saved / "build-engine")
    there = load_engine_policy(proj / "artifacts" / "build-engine" / "fp32")
    rng = np.random.default_rng(0)
    obs = {}
    for spec in read_json(saved / "build-engine" / "engine.json")["inputs"]:
        shape = spec["shape"]
        if "images" in spec["name"]:  # engine input [1, 3, H, W]; observation HWC uint8
            obs[spec["name"]] = rng.integers(0, 256, (shape[-2], shape[-1], 3), dtype=np.uint8)
        else:
            obs[spec["name"]] = rng.normal(0, 0.3, shape[-1]).astype(np.float32)
    np.testing.assert_allclose(there.predict_chunk(obs), here.predict_chunk(obs), rtol=1e-4, atol=1e-5)
    # Same protocol measured: the same metric keys (values are timings of two different interpreters).
    m_local = read_json(saved / "benchmark" / "metrics.json")
    m_remote = read_json(proj / "artifacts" / "benchmark" / "fp32" / "metrics.json")
    assert set(m_local) == set(m_remote)
    status = run_cmd([str(VENV_BIN / "dvc"), "status"], cwd=proj, env=env)
    assert "changed" not in status.stdout, status.stdout
