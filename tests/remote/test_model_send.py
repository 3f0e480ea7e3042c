"""`edgeflow model fetch --host`'s second half: a resolved engine folder sent to the device over real SSH
(loopback sshd), unpacked aside and renamed into place."""

from __future__ import annotations

import argparse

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
