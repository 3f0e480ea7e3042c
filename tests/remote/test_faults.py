"""Connections cut mid-transfer (by killing the real sshd's sessions or the daemon itself): every run
completes after retries, resuming where it stopped, or fails with one clear line; nothing partial is
ever left in artifacts/."""

from __future__ import annotations

import os
import re
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from edgeflow.core.artifacts import verify_manifest
from edgeflow.remote.testing import LoopbackSshd

pytestmark = pytest.mark.sshd


def partial_blob(workdir: Path, min_bytes: int = 2_000_000) -> Callable[[], bool]:
    """True while an input blob is half-way into the device store (at least ``min_bytes`` of it)."""

    def check() -> bool:
        store = workdir / "store"
        return any(p.stat().st_size >= min_bytes for p in store.glob(".part-*")) if store.is_dir() else False

    return check


def stage_running(workdir: Path) -> Callable[[], bool]:
    """True once the stage has logged its first line on the device and has not finished."""

    def check() -> bool:
        for d in workdir.glob("runs/*"):
            log = d / "stage.log"
            if log.exists() and b"remote-echo: read" in log.read_bytes() and not (d / "exit.json").exists():
                return True
        return False

    return check


def partial_fetch(artifacts: Path) -> Callable[[], bool]:
    def check() -> bool:
        return any(p.stat().st_size > 0 for p in artifacts.glob(".tmp-remote-echo-remote-*/payload.bin"))

    return check


class Cutter(threading.Thread):
    """Once ``when()`` holds, drop the connections (or kill the daemon and start it again later)."""

    def __init__(
        self, sshd: LoopbackSshd, when: Callable[[], bool], kill_daemon_s: float | None = None
    ) -> None:
        super().__init__(daemon=True)
        self.sshd, self.when, self.kill_daemon_s = sshd, when, kill_daemon_s
        self.fired = threading.Event()
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                hit = self.when()
            except OSError:
                hit = False
            if hit:
                if self.kill_daemon_s is None:
                    self.sshd.cut()
                else:
                    self.sshd.kill()
                    self.fired.set()
                    time.sleep(self.kill_daemon_s)
                    self.sshd.start()
                self.fired.set()
                return
            time.sleep(0.002)


def _run_with_cut(proj, cutter: Cutter):
    cutter.start()
    try:
        proc = proj.run(timeout=300)
    finally:
        cutter.stop.set()
        cutter.join(timeout=30)
        if cutter.sshd.proc is None:
            cutter.sshd.start()
    return proc


@pytest.mark.slow
@pytest.mark.parametrize("phase", ["send", "run", "fetch"])
def test_connection_cut_mid_phase_is_retried_and_resumed(make_echo_project, sshd, tmp_path, phase):
    data = os.urandom(24_000_000 if phase == "send" else 100_000)
    proj = make_echo_project(input_bytes=data)
    workdir = Path(proj.device["workdir"])
    proj.write_params(payload_mb=12.0 if phase == "fetch" else 0.1, sleep_s=1.5 if phase == "run" else 0.0)
    when = {
        "send": partial_blob(workdir),
        "run": stage_running(workdir),
        "fetch": partial_fetch(proj.root / "artifacts"),
    }[phase]
    cutter = Cutter(sshd, when)
    proc = _run_with_cut(proj, cutter)
    assert cutter.fired.is_set(), f"the cut never happened during {phase}"
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "connection to edgeflow-test-device lost" in proc.stderr and "retry 1/4" in proc.stderr
    assert verify_manifest(proj.out) == [] and (proj.out / "copy.bin").read_bytes() == data
    assert proj.leftovers() == []
    if phase == "run":  # re-attached to the same remote run: the stage ran once, its log was not repeated
        assert len(list(workdir.glob("runs/*"))) == 1
        assert proc.stderr.count("[device] remote-echo: read") == 1
    if phase == "send":  # resumed: the retry sent only what the partial blob on the device lacked
        sent = [float(m) for m in re.findall(r"sending \d+ file\(s\), ([\d.]+) MB", proc.stderr)]
        assert len(sent) >= 2 and sent[-1] <= sent[0] - 1.9, sent  # the >= 2 MB already there were not resent


@pytest.mark.slow
def test_sshd_killed_mid_transfer_and_restarted(make_echo_project, sshd):
    data = os.urandom(24_000_000)
    proj = make_echo_project(input_bytes=data)
    cutter = Cutter(sshd, partial_blob(Path(proj.device["workdir"])), kill_daemon_s=1.0)
    proc = _run_with_cut(proj, cutter)
    assert cutter.fired.is_set()
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "retry" in proc.stderr
    assert (proj.out / "copy.bin").read_bytes() == data and proj.leftovers() == []


def test_device_gone_for_good_fails_with_one_line(make_echo_project, sshd):
    proj = make_echo_project(retries=2, backoff_s=0.2)
    sshd.kill()
    try:
        proc = proj.run()
    finally:
        sshd.start()
    assert proc.returncode == 2
    last = proc.stderr.strip().splitlines()[-1]
    assert "the connection to device 'edgeflow-test-device' failed 3 times" in last
    assert "Connection refused" in last
    assert not proj.out.exists() and proj.leftovers() == []
