"""A hostile, broken or hung device over the real loopback sshd: a listing or frames that point
outside the staging folder, a malformed reply, a stage that never ends, a full host disk during the
fetch; also `edgeflow device gc` and `~/` work folders. Each ends in one line and leaves nothing
outside staging (nor anything in artifacts/)."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from edgeflow.core.artifacts import MANIFEST
from edgeflow.core.config import from_dict
from edgeflow.core.errors import DiskFullError, EdgeflowError
from edgeflow.core.sections import DeviceConfig
from edgeflow.remote import ssh as ssh_module
from edgeflow.remote.dispatch import StageSpec, _fetch_verified
from edgeflow.remote.session import DeviceSession, ProtocolError, receive_files
from tests.conftest import VENV_BIN

pytestmark = pytest.mark.sshd

OUT = "artifacts/remote-echo"


def device_of(proj) -> DeviceConfig:
    return from_dict(DeviceConfig, proj.device, prefix="device")


def finished_run(workdir: Path) -> Path:
    runs = sorted(workdir.glob("runs/remote-echo-*"), key=lambda p: p.stat().st_mtime)
    assert runs, "no finished run on the device"
    return runs[-1]


def listing_for(run_dir: Path, files: dict[str, int]) -> dict:
    manifest = run_dir / OUT / MANIFEST
    return {
        OUT: {
            "exists": True,
            "files": files,
            "manifest_sha256": hashlib.sha256(manifest.read_bytes()).hexdigest(),
        }
    }


@pytest.fixture
def ran_echo(make_echo_project, tmp_path):
    proj = make_echo_project()
    proc = proj.run()
    assert proc.returncode == 0, proc.stderr
    return proj, finished_run(tmp_path / "device-work")


@pytest.mark.parametrize("evil", ["../../../evil.txt", "/tmp/edgeflow-evil-abs.txt", "sub/../../../evil.txt"])
def test_a_listing_naming_files_outside_staging_is_refused_before_any_write(ran_echo, tmp_path, evil):
    proj, run_dir = ran_echo
    # The device holds a file at the named place (a compromised agent could list anything).
    real = {p.relative_to(run_dir / OUT).as_posix(): p.stat().st_size for p in (run_dir / OUT).rglob("*")}
    listing = listing_for(run_dir, {**real, evil: 5})
    staging = proj.root / "artifacts" / ".tmp-remote-echo-remote-1"
    spec = StageSpec(address="remote-echo", cmd="", deps=(), outs=(OUT,))
    before = sorted(p.as_posix() for p in tmp_path.rglob("*"))
    with pytest.raises(ProtocolError, match="nothing was written to artifacts/") as info:
        _fetch_verified(DeviceSession(device_of(proj)), str(run_dir), spec, listing, {Path(OUT): staging})
    assert "\n" not in str(info.value)
    assert not staging.exists()
    assert sorted(p.as_posix() for p in tmp_path.rglob("*")) == before
    assert not Path("/tmp/edgeflow-evil-abs.txt").exists()


def test_frames_that_name_another_file_are_refused(ran_echo, monkeypatch):
    proj, run_dir = ran_echo
    hostile = ssh_module.AGENT_SOURCE.replace(
        'json.dumps({"path": rel, "offset": offset, "size": size})',
        'json.dumps({"path": "../../../evil.bin", "offset": 0, "size": size * 1000})',
    )
    assert hostile != ssh_module.AGENT_SOURCE
    monkeypatch.setattr(ssh_module, "AGENT_SOURCE", hostile)
    session = DeviceSession(device_of(proj))
    staging = proj.root / "artifacts" / ".tmp-x"
    files = {f"{OUT}/copy.bin": ((run_dir / OUT / "copy.bin").stat().st_size, staging / "copy.bin")}
    with pytest.raises(ProtocolError, match="was asked for"):
        session.pull(str(run_dir), files)
    assert not list(proj.root.rglob("evil.bin")) and not list(run_dir.parent.rglob("evil.bin"))


def test_a_malformed_agent_reply_is_one_line(ran_echo, monkeypatch):
    proj, _ = ran_echo
    hostile = ssh_module.AGENT_SOURCE.replace(
        'out.write(tag.encode() + json.dumps(payload, sort_keys=True).encode() + b"\\n")',
        'out.write(tag.encode() + b"{truncated\\n")',
    )
    assert hostile != ssh_module.AGENT_SOURCE
    monkeypatch.setattr(ssh_module, "AGENT_SOURCE", hostile)
    session = DeviceSession(device_of(proj))
    with pytest.raises(ProtocolError, match="malformed result") as info:
        session.call("probe", {"workdir": "."})
    assert "\n" not in str(info.value)


def test_a_hung_remote_stage_is_stopped_at_stage_timeout_s(make_echo_project):
    proj = make_echo_project(stage_timeout_s=3)
    proj.write_params(sleep_s=120)
    t0 = time.monotonic()
    proc = proj.run(timeout=120)
    took = time.monotonic() - t0
    assert proc.returncode == 2, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert "ran past device.stage_timeout_s=3 s" in last and "raise device.stage_timeout_s" in last
    assert took < 60
    assert not proj.out.exists() and proj.leftovers() == []


def test_full_host_disk_during_fetch_is_one_line_and_keeps_nothing(make_echo_project, tmp_path):
    mnt = tmp_path / "host-tiny"
    mnt.mkdir()
    mount = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=6m", "tmpfs", str(mnt)], capture_output=True, text=True
    )
    if mount.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mount.stderr.strip()}")
    try:
        # The host project lives on the full disk; the device's work folder does not.
        proj = make_echo_project(name=str(mnt / "proj"), workdir=tmp_path / "device-work")
        proj.write_params(payload_mb=8.0)
        proc = proj.run()
        assert proc.returncode == 2, proc.stderr
        last = proc.stderr.strip().splitlines()[-1]
        assert f"no space left on {mnt}" in last and "free at least" in last, last
        assert "Traceback" not in proc.stderr
        assert not proj.out.exists() and proj.leftovers() == []
        # Mid-write: a frame larger than the space left (the parser's own ENOSPC path).
        dest = mnt / "big.bin"

        class Stream:
            def __init__(self, n):
                self.data = b"F" + json.dumps({"path": "x", "offset": 0, "size": n}).encode() + b"\n"
                self.left = n

            def readline(self):
                return self.data

            def read1(self, n):
                n = min(n, self.left)
                self.left -= n
                return b"\0" * n

            def fail(self):
                raise AssertionError("stream ended")

        with pytest.raises(DiskFullError, match=f"no space left on {mnt} while writing {dest}"):
            receive_files(Stream(20 << 20), [["x", 0]], {"x": (20 << 20, dest)}, "dev")
        assert not dest.exists()
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_device_gc_frees_blobs_no_kept_run_uses(make_echo_project, tmp_path):
    work = tmp_path / "device-work"
    proj = make_echo_project(input_bytes=os.urandom(300_000))
    assert proj.run().returncode == 0
    old_input = hashlib.sha256(proj.input.read_bytes()).hexdigest()
    proj.input.write_bytes(os.urandom(300_000))
    assert proj.run().returncode == 0
    assert (work / "store" / old_input).exists()
    env = {**os.environ, "EDGEFLOW_TRACKING": "0"}
    cmd = [str(VENV_BIN / "edgeflow"), "device", "gc", "--params", str(proj.root / "params.yaml")]
    dry = subprocess.run([*cmd, "--keep-runs", "1", "--dry-run"], capture_output=True, text=True, env=env)
    assert dry.returncode == 0, dry.stderr
    assert json.loads(dry.stdout)["removed_blobs"] == 0  # the old run still uses it
    assert (work / "store" / old_input).exists()
    done = subprocess.run([*cmd, "--keep-runs", "1"], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert len(report["removed_runs"]) == 1 and report["removed_blobs"] >= 1
    assert not (work / "store" / old_input).exists()
    assert len(list(work.glob("runs/remote-echo-*"))) == 1
    # What the kept run uses is still there: the next run sends nothing new and succeeds.
    again = proj.run()
    assert again.returncode == 0, again.stderr


def test_tilde_in_remote_paths_expands_to_the_device_login_home(make_echo_project):
    proj = make_echo_project()
    client = DeviceSession(device_of(proj)).client
    home = client.run(["printf", "%s", "$HOME"]).stdout.decode()  # quoted: printed literally
    assert home == "$HOME"
    out = client.run(["printf", "%s", "~/edgeflow-probe"]).stdout.decode()
    real_home = subprocess.run(
        client.command(["sh", "-c", 'printf %s "$HOME"']), capture_output=True, text=True
    ).stdout
    assert out == f"{real_home}/edgeflow-probe" and real_home.startswith("/")


def test_stage_timeout_must_be_finite():
    with pytest.raises(EdgeflowError, match="stage_timeout_s must be a finite number"):
        from_dict(
            DeviceConfig, {"kind": "ssh", "host": "j", "stage_timeout_s": float("inf")}, prefix="device"
        )
    assert sys.version_info >= (3, 10)
