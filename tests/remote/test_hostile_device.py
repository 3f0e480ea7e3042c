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


def test_an_endless_agent_reply_line_is_refused_at_the_cap(ran_echo, monkeypatch):
    from edgeflow.remote.session import MAX_REPLY_LINE_BYTES

    proj, _ = ran_echo
    # One line that never ends: without the cap the host would buffer it until its memory ran out.
    hostile = ssh_module.AGENT_SOURCE.replace(
        'out.write(tag.encode() + json.dumps(payload, sort_keys=True).encode() + b"\\n")',
        'out.write(tag.encode())\n    while True:\n        out.write(b"x" * 65536)',
    )
    assert hostile != ssh_module.AGENT_SOURCE
    monkeypatch.setattr(ssh_module, "AGENT_SOURCE", hostile)
    session = DeviceSession(device_of(proj))
    t0 = time.monotonic()
    with pytest.raises(ProtocolError, match=r"sent a reply line longer than 8 MiB") as info:
        session.call("probe", {"workdir": "."})
    msg = str(info.value)
    assert "\n" not in msg and f"device '{proj.device['host']}'" in msg
    assert MAX_REPLY_LINE_BYTES == 8 << 20 and time.monotonic() - t0 < 60


def test_a_long_stage_log_line_comes_in_pieces_under_the_cap(ran_echo, monkeypatch):
    from edgeflow.remote import agent

    # The honest agent never sends a line near the cap: a 200 KiB log line (a progress bar redrawn
    # with \r) arrives in pieces, offsets adding up to the log's size.
    _, run_dir = ran_echo
    log = run_dir / "stage.log"
    body = b"start\n" + b"\rprogress 42%" * 16_000 + b"\nend\n"
    log.write_bytes(body)
    out = __import__("io").BytesIO()
    monkeypatch.setattr(agent.sys, "stdout", type("O", (), {"buffer": out})())
    status = agent._follow(str(run_dir), 0)
    lines = out.getvalue().splitlines()
    assert max(len(x) for x in lines) < 70_000 and status["log_bytes"] == len(body)
    assert b"".join(x.split(b"\t", 1)[1] for x in lines) == body.replace(b"\r", b"").replace(b"\n", b"")


def test_a_device_that_never_answers_is_given_up_on_at_stage_timeout_plus_grace(ran_echo, monkeypatch):
    from edgeflow.remote import session as session_module

    proj, _ = ran_echo
    # A hostile agent that ignores the stage timeout and keeps the connection alive with log lines.
    hostile = ssh_module.AGENT_SOURCE.replace(
        "def run(req):\n",
        'def run(req):\n    while True:\n        sys.stdout.buffer.write(b"L0\\tstill working\\n")\n'
        "        sys.stdout.buffer.flush()\n        time.sleep(0.2)\n",
    )
    assert hostile != ssh_module.AGENT_SOURCE
    monkeypatch.setattr(ssh_module, "AGENT_SOURCE", hostile)
    monkeypatch.setattr(session_module, "STAGE_ANSWER_GRACE_S", 2.0)
    assert session_module.stage_answer_grace_s(14400) == 1440  # the fraction, for long timeouts
    session = DeviceSession(device_of(proj))
    logged = []
    t0 = time.monotonic()
    with pytest.raises(session_module.AnswerTimeoutError) as info:
        session.run_stage({"workdir": proj.device["workdir"], "timeout_s": 1.0}, logged.append)
    took = time.monotonic() - t0
    msg = str(info.value)
    assert msg.startswith(f"device '{proj.device['host']}' did not answer within 3 s") and "\n" not in msg
    assert "device.stage_timeout_s=1 s + 2 s grace" in msg
    assert "still working" in logged and 3 <= took < 20  # not retried: a deadline is not a dropped link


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


PROBE_EDITS = [
    ('"python": platform.python_version(),', '"python": "3.x",'),
    ('"python": platform.python_version(),', '"python": 3.10,'),
    ('        "memory": _meminfo(),', '        "memory": "lots",'),
    ('        "edgeflow": _version("edgeflow"),', '        "edgeflow": 7,'),
    ("    return info\n\n\n# ---", "    return {}\n\n\n# ---"),
]


def test_a_probe_reply_of_the_wrong_types_is_one_line(make_echo_project, monkeypatch):
    """`edgeflow device check` / `setup` read the probe's answer only after checking its types
    (``{"python": "3.x"}``, ``3.10`` as a number, ``{}`` were tracebacks)."""
    from edgeflow.remote.provision import check_device
    from edgeflow.remote.session import ProtocolError

    device = device_of(make_echo_project())
    source = ssh_module.AGENT_SOURCE
    for old, new in PROBE_EDITS:
        hostile = source.replace(old, new, 1)
        assert hostile != source, old
        monkeypatch.setattr(ssh_module, "AGENT_SOURCE", hostile)
        with pytest.raises(ProtocolError, match=r"device '.*' answered the probe with \w+=") as err:
            check_device(device)
        assert "\n" not in str(err.value), new
    # A probe without a packages table is no error: the summary says none.
    monkeypatch.setattr(
        ssh_module,
        "AGENT_SOURCE",
        source.replace('        "packages": {', '        "packages": None and {', 1),
    )
    assert check_device(device)["summary"]["onnxruntime"] is None
