"""Remote execution of a device-bound stage through a real sshd into a real Python 3.10 device venv."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from edgeflow.core.artifacts import read_json, verify_manifest
from tests.conftest import VENV_BIN
from tests.remote.conftest import HOSTILE

pytestmark = pytest.mark.sshd


def _outputs(out: Path) -> dict[str, bytes]:
    return {n: (out / n).read_bytes() for n in ("copy.bin", "payload.bin")}


def test_dvc_repro_runs_the_stage_on_the_device_and_matches_a_local_run(
    make_echo_project, tmp_path, mlflow_uri
):
    # A workdir no shell could take unquoted: if any remote argument were not shlex-quoted, the
    # command would break or run the embedded `touch PWNED`.
    workdir = tmp_path / HOSTILE / "work"
    proj = make_echo_project(input_bytes=os.urandom(300_000), workdir=workdir)
    proj.write_params(payload_mb=0.5)
    proc = proj.run(args=[str(VENV_BIN / "dvc"), "repro"], env={"EDGEFLOW_TRACKING": "1"})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    log = proc.stdout + proc.stderr
    assert "[device] remote-echo: read 300000 bytes, python 3.10.13" in log
    # The device's own view: Python 3.10, the device venv, no torch, tracking off there.
    env = read_json(proj.out / "env.json")
    assert env["python"] == "3.10.13" and env["on_device"] == "1" and env["tracking"] == "0"
    assert env["executable"].startswith(proj.device["venv"])
    assert env["torch_importable"] is False and env["lerobot_importable"] is False
    assert HOSTILE in env["cwd"]
    manifest = read_json(proj.out / "manifest.json")
    assert manifest["versions"]["python"] == "3.10.13" and "torch" not in manifest["versions"]
    assert verify_manifest(proj.out) == []
    assert not list(tmp_path.rglob("PWNED*")) and not Path.home().joinpath("PWNED").exists()
    # DVC sees an ordinary local stage: it is up to date afterwards.
    status = proj.run(args=[str(VENV_BIN / "dvc"), "status", "--json"])
    assert json.loads(status.stdout or "{}") == {}, status.stdout
    assert proj.leftovers() == []
    # The same stage run locally gives byte-identical outputs.
    remote = _outputs(proj.out)
    local = make_echo_project(input_bytes=proj.input.read_bytes(), name="local")
    local.device = {**local.device, "kind": "local"}
    local.write_params(payload_mb=0.5)
    assert local.run().returncode == 0
    assert _outputs(local.out) == remote
    assert read_json(local.out / "env.json")["on_device"] == ""
    # The host's MLflow run holds the metrics the device measured, tagged with the device.
    import mlflow

    runs = mlflow.search_runs(
        experiment_names=["remote-tests"], filter_string="tags.stage = 'remote-echo'", output_format="list"
    )
    assert runs, "no MLflow run recorded on the host"
    run = runs[0]
    assert run.data.metrics["remote_echo.input_bytes"] == 300_000
    assert run.data.tags["device.host"] == proj.device["host"] and run.data.tags["device.python"] == "3.10.13"
    assert run.data.metrics["remote.sent_bytes"] >= 300_000


def test_second_run_sends_only_what_changed(make_echo_project):
    proj = make_echo_project(input_bytes=os.urandom(2_000_000))
    first = proj.run()
    assert first.returncode == 0, first.stderr[-3000:]
    second = proj.run()
    assert second.returncode == 0, second.stderr[-3000:]
    # Nothing new to send: the device's content store already holds every blob by sha256.
    assert "sending" not in second.stderr
    proj.input.write_bytes(os.urandom(1000))
    third = proj.run()
    assert third.returncode == 0
    assert "sending 1 file(s)" in third.stderr, third.stderr[-2000:]
    assert (proj.out / "copy.bin").read_bytes() == proj.input.read_bytes()


def test_remote_crash_shows_the_tail_and_leaves_nothing(make_echo_project):
    proj = make_echo_project()
    proj.write_params(crash="injected crash on the device")
    proc = proj.run()
    assert proc.returncode == 2
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("remote-echo: error: remote-echo failed on device") and "exit 1" in last
    assert "RuntimeError: injected crash on the device" in last
    assert "[device] Traceback (most recent call last):" in proc.stderr
    assert not proj.out.exists() and proj.leftovers() == []


def test_corrupted_remote_output_is_caught_and_the_old_output_kept(make_echo_project):
    proj = make_echo_project()
    assert proj.run().returncode == 0
    before = {p.name: p.read_bytes() for p in proj.out.iterdir()}
    proj.write_params(corrupt=True, payload_mb=0.2)
    proc = proj.run()
    assert proc.returncode == 2
    assert "copy.bin from device" in proc.stderr and "does not match the sha256" in proc.stderr
    assert {p.name: p.read_bytes() for p in proj.out.iterdir()} == before
    assert proj.leftovers() == []


def test_changed_host_key_is_refused(make_echo_project, sshd, tmp_path):
    # No shared master connection: it would have been verified against the old key already.
    proj = make_echo_project(multiplex=False)
    # known_hosts trusts a different key than the one the server presents (a reinstalled device,
    # or a man in the middle).
    from edgeflow.remote.testing import keygen

    other = tmp_path / "other_host_key"
    keygen(other)
    saved = sshd.known_hosts.read_text()
    sshd.trust_host_key(other)
    try:
        proc = proj.run()
    finally:
        sshd.known_hosts.write_text(saved)
    assert proc.returncode == 2
    assert "host key of device 'edgeflow-test-device' has CHANGED" in proc.stderr
    assert "retry" not in proc.stderr  # not a transient failure
    assert not proj.out.exists() and proj.leftovers() == []


def test_full_remote_disk_fails_clearly(make_echo_project, tmp_path):
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    mount = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(mnt)], capture_output=True, text=True
    )
    if mount.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mount.stderr.strip()}")
    try:
        proj = make_echo_project(input_bytes=os.urandom(12_000_000), workdir=mnt / "work")
        proc = proj.run()
        assert proc.returncode == 2
        assert "device's disk is too full" in proc.stderr.strip().splitlines()[-1]
        assert not proj.out.exists() and proj.leftovers() == []
        # Inputs fit but the stage's own output does not: the stage fails on the device, visibly.
        proj.input.write_bytes(os.urandom(1_000_000))
        proj.write_params(payload_mb=9.0)
        proc = proj.run()
        assert proc.returncode == 2
        assert "no space left" in proc.stderr.lower()
        assert not proj.out.exists() and proj.leftovers() == []
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)
