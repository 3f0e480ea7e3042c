"""`edgeflow device check` / `setup` against the loopback sshd and the Python 3.10 device venv."""

from __future__ import annotations

import json
import subprocess

import pytest
import yaml

from tests.conftest import VENV_BIN, run_cmd
from tests.remote.conftest import device_section

pytestmark = pytest.mark.sshd


@pytest.fixture
def device_params(tmp_path, sshd, device_venv, device_python):
    params = tmp_path / "params.yaml"
    params.write_text(
        yaml.safe_dump({"device": device_section(sshd, tmp_path / "work", device_venv, device_python)})
    )
    return params


def test_device_venv_is_python310_without_torch_or_lerobot(sshd, device_venv):
    # Through the sshd, as the device sees it.
    py = str(device_venv / "bin" / "python")
    assert sshd.ssh(py, "-c", "import sys; print(sys.version.split()[0])").stdout.strip() == "3.10.13"
    for module in ("torch", "lerobot", "mlflow"):
        proc = sshd.ssh(py, "-c", f"import {module}")
        assert proc.returncode != 0 and "ModuleNotFoundError" in proc.stderr, module
    assert sshd.ssh(py, "-c", "import onnxruntime, numpy, edgeflow.stage").returncode == 0


def test_device_check_reports_the_device(device_params, tmp_path):
    proc = run_cmd(
        [str(VENV_BIN / "edgeflow"), "device", "check", "--json", "--params", str(device_params)],
        cwd=tmp_path,
    )
    report = json.loads(proc.stdout)
    s = report["summary"]
    assert s["python"] == "3.10.13" and s["python_ok"] is True
    assert s["edgeflow"] == "0.1.0"
    assert "CPUExecutionProvider" in s["onnxruntime_providers"]
    assert s["tensorrt"] is None  # not on this machine; a Jetson reports its version
    assert s["memory_total_mb"] > 1000 and s["swap_total_mb"] is not None
    assert s["tegrastats"] is None and s["torch_in_venv"] is False
    assert (
        report["venv"]["python_executable"].startswith(str(tmp_path.parent))
        or report["venv"]["python_executable"]
    )
    human = run_cmd(
        [str(VENV_BIN / "edgeflow"), "device", "check", "--params", str(device_params)], cwd=tmp_path
    )
    assert "onnxruntime_providers" in human.stdout and "3.10.13" in human.stdout


def test_device_check_without_venv_says_to_run_setup(device_params, tmp_path):
    data = yaml.safe_load(device_params.read_text())
    data["device"]["venv"] = str(tmp_path / "no venv here")
    device_params.write_text(yaml.safe_dump(data))
    proc = run_cmd(
        [str(VENV_BIN / "edgeflow"), "device", "check", "--json", "--params", str(device_params)],
        cwd=tmp_path,
    )
    report = json.loads(proc.stdout)
    assert report["venv"] is None and "edgeflow device setup" in report["venv_error"]
    assert report["summary"]["python"] == "3.10.13"


@pytest.mark.slow
def test_device_setup_rebuilds_and_reinstalls_the_wheel(device_params, tmp_path, device_venv):
    # The full first-time setup (venv from Python 3.10, every device wheel) is what `make device-env`
    # runs through this same code; here: a rerun after a code change, which must be offline and quick.
    from tests.remote.conftest import DEVICE_ENV

    # The device work folder make device-env used: its store holds the wheels, so only edgeflow's own
    # new wheel travels (skipped by sha256).
    data = yaml.safe_load(device_params.read_text())
    data["device"]["workdir"] = str(DEVICE_ENV / "device-work")
    device_params.write_text(yaml.safe_dump(data))
    stamp = device_venv / "lib" / "python3.10" / "site-packages" / "edgeflow" / "__init__.py"
    before = stamp.stat().st_mtime
    proc = run_cmd(
        [
            str(VENV_BIN / "edgeflow"),
            "device",
            "setup",
            "--params",
            str(device_params),
            "--wheelhouse",
            str(DEVICE_ENV / "wheelhouse"),
        ],
        cwd=tmp_path,
        timeout=300,
    )
    info = json.loads(proc.stdout)
    assert info["python"] == "3.10.13" and info["edgeflow"] == "0.1.0"
    assert info["torch_importable"] is False and info["lerobot_importable"] is False
    assert stamp.stat().st_mtime > before
    assert "[device] Successfully installed edgeflow-0.1.0" in proc.stderr


@pytest.mark.slow
def test_online_setup_uses_the_wheelhouse_and_pins_every_dependency(device_params, tmp_path, device_venv):
    """`device setup --wheelhouse DIR --online`: the wheels are used first (the index only for what they
    lack) and every dependency is pinned by requirements/device.lock (it was whatever the index had)."""
    from tests.remote.conftest import DEVICE_ENV

    data = yaml.safe_load(device_params.read_text())
    data["device"]["workdir"] = str(DEVICE_ENV / "device-work")
    device_params.write_text(yaml.safe_dump(data))
    proc = run_cmd(
        [
            str(VENV_BIN / "edgeflow"),
            "device",
            "setup",
            "--params",
            str(device_params),
            "--wheelhouse",
            str(DEVICE_ENV / "wheelhouse"),
            "--online",
        ],
        cwd=tmp_path,
        timeout=300,
    )
    wheels = DEVICE_ENV / "device-work" / "wheels"
    deps = next(
        ln for ln in proc.stderr.splitlines() if "$ " in ln and "[device]" in ln and "--no-deps" not in ln
    )
    assert f"--find-links {wheels}" in deps and f"-c {wheels / 'constraints.txt'}" in deps, deps
    assert "--no-index" not in deps
    pins = (wheels / "constraints.txt").read_text().splitlines()
    assert "onnxruntime==1.23.2" in pins and "numpy==2.2.6" in pins and all("==" in p for p in pins)
    assert json.loads(proc.stdout)["edgeflow"] == "0.1.0"
    # a wheelhouse's own version wins over the lock's
    from edgeflow.remote.provision import device_constraints

    lock = "numpy==2.2.6\nonnx==1.23.2  # a comment\n"
    assert device_constraints(lock, ["numpy-2.3.0-cp310-cp310-linux_aarch64.whl"]).splitlines() == [
        "numpy==2.3.0",
        "onnx==1.23.2",
    ]


def test_setup_needs_a_wheelhouse_or_online(device_params, tmp_path):
    proc = subprocess.run(
        [str(VENV_BIN / "edgeflow"), "device", "setup", "--params", str(device_params)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "--wheelhouse" in proc.stderr.strip().splitlines()[-1]


def test_unknown_host_key_is_refused(device_params, sshd, tmp_path):
    data = yaml.safe_load(device_params.read_text())
    data["device"]["multiplex"] = False  # a master connection made earlier was verified already
    device_params.write_text(yaml.safe_dump(data))
    saved = sshd.known_hosts.read_text()
    sshd.known_hosts.write_text("")
    try:
        proc = subprocess.run(
            [str(VENV_BIN / "edgeflow"), "device", "check", "--params", str(device_params)],
            cwd=tmp_path,
            capture_output=True,
            text=True,
        )
    finally:
        sshd.known_hosts.write_text(saved)
    assert proc.returncode == 2
    assert "has no trusted host key in known_hosts" in proc.stderr
