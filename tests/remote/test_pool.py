"""A pool of devices (device.hosts): concurrent stages each take a free device, one stage per device at
a time, and the lock is released on any exit. Two loopback sshd "devices" with their own aliases, host
keys and ports in one ssh_config; the real remote-echo stage through the real dispatch.

Both loopback devices live on this machine's filesystem and share the device work folder (a real pair
of Jetsons has a store each): the first test warms the shared store once so that the concurrent runs
send only their own, distinct inputs.
"""

from __future__ import annotations

import json
import os
import re
import signal
import time
from collections.abc import Iterator
from itertools import combinations
from pathlib import Path

import pytest

from edgeflow.core.sections import DeviceConfig
from edgeflow.remote.pool import LOCK_DIR_ENV, holder, lock_path
from edgeflow.remote.testing import LoopbackSshd
from tests.remote.conftest import EchoProject, device_section

TAKEN = re.compile(r"device (\S+) taken for remote-echo")


@pytest.fixture(scope="module")
def two_devices(
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[tuple[LoopbackSshd, LoopbackSshd, Path]]:
    root = tmp_path_factory.mktemp("pool")
    a = LoopbackSshd(root / "a", alias="edgeflow-dev-a").prepare()
    b = LoopbackSshd(root / "b", alias="edgeflow-dev-b").prepare()
    a.start()
    b.start()
    config = root / "ssh_config"
    config.write_text(a.ssh_config.read_text() + b.ssh_config.read_text())
    yield a, b, config
    a.stop()
    b.stop()


@pytest.fixture
def pool_env(tmp_path: Path) -> dict:
    return {LOCK_DIR_ENV: str(tmp_path / "locks")}


def _projects(tmp_path, two_devices, device_venv, device_python, n: int, **device) -> list[EchoProject]:
    a, b, config = two_devices
    section = device_section(a, tmp_path / "device-work", device_venv, device_python)
    section.update(host="", hosts=[a.alias, b.alias], ssh_config=str(config), keep_runs=50, **device)
    # Distinct inputs: each run sends its own blob (and its own params.yaml, through remote_echo).
    return [EchoProject(tmp_path / f"p{i}", section, f"input {i}\n".encode() * 500) for i in range(n)]


@pytest.mark.sshd
@pytest.mark.slow
def test_three_concurrent_stages_on_two_devices_never_share_one(
    tmp_path, two_devices, device_venv, device_python, pool_env
):
    warm, *projects = _projects(tmp_path, two_devices, device_venv, device_python, 4)
    first = warm.run(env=pool_env)
    assert first.returncode == 0, first.stdout + first.stderr
    for i, p in enumerate(projects):
        p.write_params(sleep_s=4.0, payload_mb=0.01 * (i + 1))
    procs = [p.run(env=pool_env, popen=True) for p in projects]
    outs = [proc.communicate(timeout=300)[0] for proc in procs]
    for proc, out in zip(procs, outs, strict=True):
        assert proc.returncode == 0, out[-3000:]

    used = [TAKEN.search(out).group(1) for out in outs]
    a, b, _ = two_devices
    assert set(used) == {a.alias, b.alias}, used
    spans = [json.loads((p.out / "env.json").read_text()) for p in projects]
    spans = [(s["started"], s["ended"]) for s in spans]
    for (i, si), (j, sj) in combinations(enumerate(spans), 2):
        overlap = min(si[1], sj[1]) - max(si[0], sj[0])
        if used[i] == used[j]:
            assert overlap < 0, f"runs {i} and {j} overlapped {overlap:.1f} s on {used[i]}"
    assert any(min(si[1], sj[1]) > max(si[0], sj[0]) for si, sj in combinations(spans, 2)), (
        "two devices, yet no two stages ran at the same time"
    )
    assert sum("waiting for one" in out for out in outs) >= 1, "the third stage must have waited"


@pytest.mark.sshd
@pytest.mark.slow
def test_the_device_lock_is_released_on_kill_9_and_on_a_crash(
    tmp_path, two_devices, device_venv, device_python, pool_env
):
    a, _, _ = two_devices
    hold, busy, after_kill, crash, after_crash = _projects(
        tmp_path, two_devices, device_venv, device_python, 5, pool_wait_s=1.0
    )
    for p in (hold, busy, after_kill, crash, after_crash):  # a pool of one device
        p.device["hosts"] = [a.alias]
    hold.write_params(sleep_s=20.0)
    busy.write_params()
    after_kill.write_params()
    crash.write_params(crash="boom on the device")
    after_crash.write_params()

    proc = hold.run(env=pool_env, popen=True)
    lock = lock_path(a.alias, Path(pool_env[LOCK_DIR_ENV]))
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and holder(lock).get("pid") != proc.pid:
        assert proc.poll() is None, proc.stdout.read()
        time.sleep(0.05)
    assert holder(lock)["stage"] == "remote-echo"

    refused = busy.run(env=pool_env)
    assert refused.returncode == 2
    line = refused.stderr.strip().splitlines()[-1]
    assert "every device of the pool is busy" in line and f"pid {proc.pid}" in line, refused.stderr
    assert not busy.out.exists() and busy.leftovers() == []

    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    started = time.monotonic()
    got = after_kill.run(env=pool_env)
    assert got.returncode == 0, got.stdout + got.stderr  # pool_wait_s=1: the lock was free at once
    assert time.monotonic() - started < 60

    failed = crash.run(env=pool_env)
    assert failed.returncode != 0 and "boom on the device" in failed.stderr
    again = after_crash.run(env=pool_env)
    assert again.returncode == 0, again.stdout + again.stderr


def test_pool_settings_are_checked_in_one_line():
    assert DeviceConfig(kind="ssh", host="a").pool == ["a"]
    assert DeviceConfig(kind="ssh", hosts=["a", "b"]).pool == ["a", "b"]
    assert DeviceConfig(kind="ssh", host="b", hosts=["a", "b"]).pool == ["a", "b"]
    with pytest.raises(ValueError, match=r"host='c' is not in hosts=\['a', 'b'\]; with a pool, set host=''"):
        DeviceConfig(kind="ssh", host="c", hosts=["a", "b"])
    with pytest.raises(ValueError, match="hosts lists 'a' twice"):
        DeviceConfig(kind="ssh", hosts=["a", "a"])
    with pytest.raises(ValueError, match=r"hosts='-oProxyCommand=x' is not an SSH host alias"):
        DeviceConfig(kind="ssh", hosts=["a", "-oProxyCommand=x"])
    with pytest.raises(ValueError, match="pool_wait_s must be >= 0"):
        DeviceConfig(kind="ssh", host="a", pool_wait_s=-1)
    with pytest.raises(ValueError, match="host is required for kind=ssh"):
        DeviceConfig(kind="ssh")


@pytest.mark.sshd
@pytest.mark.slow
def test_a_lone_stage_fails_over_to_the_next_device_when_the_first_is_down(
    tmp_path, two_devices, device_venv, device_python, pool_env
):
    from edgeflow.remote.testing import free_port

    a, b, config = two_devices
    # A first device of the pool that is down: its alias names a port nothing listens on.
    down = "edgeflow-dev-down"
    text = (
        a.ssh_config.read_text()
        .replace(f"Host {a.alias}", f"Host {down}")
        .replace(f"Port {a.port}", f"Port {free_port()}")
    )
    pool_config = tmp_path / "ssh_config"
    pool_config.write_text(text + config.read_text())
    (proj,) = _projects(tmp_path, two_devices, device_venv, device_python, 1, retries=1, backoff_s=0.2)
    proj.device.update(hosts=[down, b.alias], ssh_config=str(pool_config))
    proj.write_params()
    got = proj.run(env=pool_env)
    assert got.returncode == 0, got.stdout + got.stderr
    out = got.stdout + got.stderr
    assert f"device {down} is unreachable" in out and "trying the next device of the pool" in out
    assert TAKEN.findall(out)[-1] == b.alias
    assert (proj.out / "copy.bin").is_file()
    # Every device of the pool down: the last one's line, once.
    proj.device.update(hosts=[down])
    proj.write_params()
    failed = proj.run(env=pool_env)
    assert failed.returncode == 2
    assert f"the connection to device '{down}' failed" in failed.stderr.strip().splitlines()[-1]
