"""A stage whose host process is killed stops on the device, and no stage ever shares a device with
such an orphan. The real remote-echo stage through the real dispatch and the loopback sshd; the host
process is killed with SIGKILL while the stage sleeps on the device."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import time
from pathlib import Path

import pytest

from edgeflow.remote.pool import LOCK_DIR_ENV
from tests.remote.test_faults import stage_running

pytestmark = [pytest.mark.sshd, pytest.mark.slow]


def _wait(check, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def _running_run(workdir: Path) -> Path:
    (run,) = [
        d
        for d in workdir.glob("runs/*")
        if (d / "stage.log").exists()
        and b"remote-echo: read" in (d / "stage.log").read_bytes()
        and not (d / "exit.json").exists()
    ]
    return run


def _stage_pid(run: Path) -> int:
    """The stage's process: the one whose working folder is the run folder (the device runs it there)."""
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            with contextlib.suppress(OSError):
                if os.readlink(proc / "cwd") == str(run) and "remote_echo" in (proc / "cmdline").read_text():
                    return int(proc.name)
    raise AssertionError(f"no stage process runs in {run}")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat").read_text() if Path(f"/proc/{pid}/stat").exists() else ""
    return bool(stat) and stat.rsplit(")", 1)[-1].split()[0] != "Z"


def _start_and_kill_the_host(proj, env: dict, workdir: Path) -> tuple[Path, int]:
    """Start the stage, wait until it runs on the device, SIGKILL its host process; (run dir, stage pid)."""
    proc = proj.run(env=env, popen=True)
    try:
        _wait(stage_running(workdir), 120, "the stage to run on the device")
    except AssertionError:
        proc.kill()
        raise AssertionError(proc.communicate()[0][-3000:]) from None
    run = _running_run(workdir)
    pid = _stage_pid(run)
    os.kill(proc.pid, signal.SIGKILL)  # the host stage dies: no Ctrl-C handler, no cleanup
    proc.communicate()
    assert _alive(pid), "the stage must still be running on the device right after its host died"
    return run, pid


def _kill_leftover(pid: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pid, signal.SIGKILL)


def test_a_stage_whose_host_is_killed_is_stopped_on_the_device(make_echo_project, tmp_path):
    workdir = tmp_path / "device-work"
    proj = make_echo_project(orphan_timeout_s=3)
    proj.write_params(sleep_s=120.0)
    env = {LOCK_DIR_ENV: str(tmp_path / "locks")}
    run, pid = _start_and_kill_the_host(proj, env, workdir)
    try:
        killed = time.monotonic()
        # Stopped once no host has followed it for 3 s (not after the stage's 120 s, nor at
        # device.stage_timeout_s): the follower saw its stdin close when the host died.
        _wait(lambda: (run / "exit.json").exists(), 60, "the device to stop the orphaned stage")
        assert time.monotonic() - killed < 45
        status = json.loads((run / "exit.json").read_text())
        assert status["orphaned"] is True and status["timed_out"] is False
        assert (
            "no host has followed the stage for 3 s (device.orphan_timeout_s)"
            in (run / "stage.log").read_text()
        )
        _wait(lambda: not _alive(pid), 10, "the stage's process to end")
    finally:
        _kill_leftover(pid)


def test_a_device_is_never_handed_out_while_an_orphan_runs_there(make_echo_project, tmp_path):
    workdir = tmp_path / "device-work"
    env = {LOCK_DIR_ENV: str(tmp_path / "locks")}
    # The default orphan timeout: the host's whole reconnect window (about a minute with the test
    # device's retries and timeouts), far longer than this test waits.
    hold = make_echo_project(name="hold")
    hold.write_params(sleep_s=120.0)
    after = make_echo_project(name="after", input_bytes=b"the next stage\n" * 100)
    run, pid = _start_and_kill_the_host(hold, env, workdir)
    try:
        # The pool's lock died with the host, so the next stage takes the device at once; the device
        # stops the orphan before it starts the new stage, instead of running both.
        started = time.monotonic()
        got = after.run(env=env, timeout=240)
        assert got.returncode == 0, got.stdout + got.stderr
        assert time.monotonic() - started < 60
        status = json.loads((run / "exit.json").read_text())
        assert status["orphaned"] is True
        assert "took the device: this run's host is gone" in (run / "stage.log").read_text()
        new = json.loads((after.out / "env.json").read_text())
        assert status["finished_unix_s"] <= new["started"], "the new stage ran beside the orphan"
        assert not _alive(pid)
        (new_run,) = [d for d in workdir.glob("runs/*") if d != run and (d / "exit.json").exists()]
        assert (
            f"stopped {run.name}, left running on this device by a host that went away"
            in (new_run / "stage.log").read_text()
        )
    finally:
        _kill_leftover(pid)
