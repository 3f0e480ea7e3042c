"""A pool of devices for device-bound stages: one stage per device at a time.

``device.hosts: [jetson-a, jetson-b]`` (or just ``device.host``, a pool of one) lists the devices a
stage may run on. Concurrent stage executions — ``dvc queue start -j N`` sweep points, or two
``dvc repro`` in two clones — each take a free device for the whole remote execution (send, run,
fetch), so two benchmarks never share a Jetson and distort each other's timings.

The lock is an exclusive ``flock`` on ``<lock dir>/<device>.lock`` on this host, held by the stage's
process: the kernel releases it when that process ends, however it ends (return, exception, Ctrl-C,
``kill -9``), so a crashed stage never leaves a device taken. The lock file names its holder (pid,
stage, time) for the "all devices busy" message. The lock dir is ``$EDGEFLOW_DEVICE_LOCK_DIR``, else
``~/.cache/edgeflow/device-locks``: every stage started from this host's user sees the same locks
(DVC's queue workers included). Hosts that share a device farm need a lock dir on a filesystem with
working ``flock`` that all of them mount.

Host side only (standard library: ``fcntl``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import logging
import os
import re
import time
from collections.abc import Iterator
from pathlib import Path

from edgeflow.core.errors import EdgeflowError
from edgeflow.core.sections import DeviceConfig

log = logging.getLogger("edgeflow.remote")

LOCK_DIR_ENV = "EDGEFLOW_DEVICE_LOCK_DIR"


class DeviceBusyError(EdgeflowError):
    """No device of the pool became free within ``device.pool_wait_s``."""


def lock_dir() -> Path:
    """Where the device locks of this host live."""
    env = os.environ.get(LOCK_DIR_ENV)
    return Path(env) if env else Path.home() / ".cache" / "edgeflow" / "device-locks"


def lock_path(host: str, root: Path | None = None) -> Path:
    """The lock file of device ``host`` (an SSH alias; made filename-safe, with a hash against clashes)."""
    slug = re.sub(r"[^A-Za-z0-9_.-]", "_", host)[:64]
    digest = hashlib.sha256(host.encode()).hexdigest()[:8]
    return (root or lock_dir()) / f"{slug}-{digest}.lock"


def _try_lock(path: Path) -> int | None:
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    except BaseException:
        os.close(fd)
        raise
    return fd


def holder(path: Path) -> dict:
    """Who holds (or last held) the lock at ``path``: pid, stage, since; ``{}`` when unknown."""
    try:
        return json.loads(path.read_text(encoding="utf-8") or "{}")
    except (OSError, ValueError):
        return {}


def _describe(host: str, info: dict) -> str:
    if not info:
        return host
    since = time.strftime("%H:%M:%S", time.localtime(info.get("since", 0)))
    return f"{host} (pid {info.get('pid')}: {info.get('stage')} since {since})"


@contextlib.contextmanager
def take_device(
    device: DeviceConfig, stage: str, *, poll_s: float = 0.5, exclude: list[str] | None = None
) -> Iterator[DeviceConfig]:
    """Hold a free device of ``device.pool`` for the body; yields ``device`` with ``host`` set to it.

    Devices are tried in the pool's order, so a lone stage gets the first one that is up (``exclude``:
    devices found unreachable, which :func:`edgeflow.remote.dispatch.run_on_device` skips). When all
    are taken it waits (polling every ``poll_s``) up to ``device.pool_wait_s`` (0: for ever), then
    fails in one line naming the holders.
    """
    pool = [h for h in device.pool if h not in (exclude or [])]
    root = lock_dir()
    root.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    waited = False
    while True:
        for host in pool:
            path = lock_path(host, root)
            fd = _try_lock(path)
            if fd is None:
                continue
            try:
                os.ftruncate(fd, 0)
                os.pwrite(
                    fd, json.dumps({"pid": os.getpid(), "stage": stage, "since": time.time()}).encode(), 0
                )
                if waited or len(device.pool) > 1:
                    log.info(
                        "device %s taken for %s (pool of %d%s)",
                        host,
                        stage,
                        len(device.pool),
                        f", after {time.monotonic() - started:.1f} s waiting" if waited else "",
                    )
                yield dataclasses.replace(device, host=host)
            finally:
                with contextlib.suppress(OSError):
                    os.ftruncate(fd, 0)
                os.close(fd)  # releases the flock (as the process's end would)
                if len(device.pool) > 1:
                    log.info("device %s released by %s", host, stage)
            return
        elapsed = time.monotonic() - started
        if device.pool_wait_s and elapsed >= device.pool_wait_s:
            busy = ", ".join(_describe(h, holder(lock_path(h, root))) for h in pool)
            raise DeviceBusyError(
                f"{stage}: every device of the pool is busy after {elapsed:.0f} s ({busy}); add devices "
                "to device.hosts, run fewer queue workers (dvc queue start -j), or raise device.pool_wait_s"
            )
        if not waited:
            log.info(
                "%s: all %d device(s) busy (%s); waiting for one",
                stage,
                len(pool),
                ", ".join(_describe(h, holder(lock_path(h, root))) for h in pool),
            )
            waited = True
        time.sleep(poll_s)
