"""`edgeflow model fetch --host`'s second half: a resolved engine folder sent to the device over real SSH
(loopback sshd), unpacked aside and renamed into place."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
import yaml

from edgeflow.tracking.cli import send_folder

from .conftest import device_section

pytestmark = pytest.mark.sshd


def test_engine_folder_lands_whole_under_the_device_workdir(sshd, tmp_path):
    folder = tmp_path / "cache" / "edgeflow-engine" / "3"
    folder.mkdir(parents=True)
    (folder / "engine.json").write_text('{"precision": "int8"}')
    (folder / "model.onnx").write_bytes(bytes(range(256)) * 40)
    workdir = tmp_path / "device-work"
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"device": device_section(sshd, workdir, workdir / "venv", "python3")}))
    args = argparse.Namespace(params=str(params), host=None, ssh_config=None)
    dest = send_folder(folder, args)
    assert dest == f"{workdir}/models/edgeflow-engine/3"
    got = workdir / "models" / "edgeflow-engine" / "3"
    assert sorted(p.name for p in got.iterdir()) == ["engine.json", "model.onnx"]
    assert (got / "model.onnx").read_bytes() == (folder / "model.onnx").read_bytes()
    (folder / "engine.json").write_text('{"precision": "fp16"}')
    send_folder(folder, args)  # a resend replaces the folder whole
    assert (got / "engine.json").read_text() == '{"precision": "fp16"}'
    assert not (workdir / "models" / "edgeflow-engine" / "3.tmp").exists()


def test_a_workdir_under_the_login_home_is_expanded_there_not_made_a_folder_named_tilde(sshd, tmp_path):
    """device.workdir: ~/edgeflow names the device login's home; the folder goes there."""
    import shutil
    import subprocess
    import uuid

    from edgeflow.remote.session import DeviceSession

    folder = tmp_path / "cache" / "edgeflow-engine" / "4"
    folder.mkdir(parents=True)
    (folder / "engine.json").write_text('{"precision": "int8"}')
    name = f"edgeflow-test-{uuid.uuid4().hex[:8]}"
    params = tmp_path / "params.yaml"
    section = device_section(sshd, tmp_path / "unused", tmp_path / "venv", "python3")
    params.write_text(yaml.safe_dump({"device": {**section, "workdir": f"~/{name}", "venv": "venv"}}))
    args = argparse.Namespace(params=str(params), host=None, ssh_config=None)
    from edgeflow.remote.cli import _device

    client = DeviceSession(_device(args)).client
    home = subprocess.run(
        client.command(["sh", "-c", 'cd && printf %s "$PWD"']), capture_output=True, text=True, check=True
    ).stdout
    assert home.startswith("/")
    home = Path(home)
    try:
        dest = send_folder(folder, args)
        assert dest == f"~/{name}/models/edgeflow-engine/4"
        assert (home / name / "models" / "edgeflow-engine" / "4" / "engine.json").is_file()
        assert not (home / "~").exists(), "a folder literally named ~ was made in the login's home"
    finally:
        shutil.rmtree(home / name, ignore_errors=True)
        if (home / "~" / name).exists():
            shutil.rmtree(home / "~" / name, ignore_errors=True)
            if not any((home / "~").iterdir()):
                (home / "~").rmdir()
