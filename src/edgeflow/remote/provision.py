"""``edgeflow device check`` and ``edgeflow device setup``: what the device has, and giving it the
device runtime (a venv with edgeflow's wheel and only its ``device`` extra: no torch, no lerobot)."""

from __future__ import annotations

import hashlib
import json
import logging
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import edgeflow
from edgeflow.core.artifacts import sha256_file
from edgeflow.core.sections import DeviceConfig
from edgeflow.remote.session import AgentError, AgentStream, DeviceSession, LogTail, ProtocolError
from edgeflow.remote.ssh import DeviceError

log = logging.getLogger("edgeflow.remote")

MIN_PYTHON = (3, 10)


def source_root() -> Path:
    """The checkout edgeflow runs from (the folder holding pyproject.toml above ``src/edgeflow``)."""
    root = Path(edgeflow.__file__).resolve().parents[2]
    if not (root / "pyproject.toml").is_file():
        raise DeviceError(
            f"edgeflow is not running from a source checkout ({root}); run device setup from one"
        )
    return root


def build_wheel(dest: Path) -> Path:
    """Build edgeflow's wheel (``pip wheel --no-deps``) from a copy of the checkout into ``dest``."""
    root = source_root()
    with tempfile.TemporaryDirectory(prefix="edgeflow-wheel-") as tmp:
        # A copy, so the shared work tree gets no build/ or *.egg-info.
        for name in ("pyproject.toml", "README.md"):
            if (root / name).exists():
                shutil.copy2(root / name, Path(tmp) / name)
        shutil.copytree(
            root / "src", Path(tmp) / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info")
        )
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "pip",
                "wheel",
                "-q",
                "--no-deps",
                "--no-build-isolation",
                "-w",
                str(dest),
                tmp,
            ],
            capture_output=True,
            text=True,
        )
        if proc.returncode != 0:
            raise DeviceError(
                f"building edgeflow's wheel failed: {(proc.stderr or proc.stdout).strip()[-300:]}"
            )
    wheels = sorted(dest.glob("edgeflow-*.whl"))
    if not wheels:
        raise DeviceError(f"pip wheel wrote no edgeflow wheel into {dest}")
    return wheels[-1]


_VERSION_RE = re.compile(r"\d+\.\d+(\.\d+)?[0-9A-Za-z.+-]*")
# Probe keys whose value is a text or null (versions, paths, names).
_PROBE_TEXT = ("edgeflow", "tensorrt", "gstreamer", "gst_launch", "tegrastats", "jetson_model", "platform")
# Probe keys whose value is a true/false answer.
_PROBE_FLAGS = ("torch_importable", "lerobot_importable")


def _number(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def check_probe_reply(info: object, host: str) -> dict[str, Any]:
    """The probe's answer checked before anything reads it (the device is an untrusted peer): one
    :class:`ProtocolError` line naming the first key of the wrong type; returns ``info``."""

    def bad(key: str, want: str) -> ProtocolError:
        got = info.get(key) if isinstance(info, dict) else info
        return ProtocolError(
            f"device '{host}' answered the probe with {key}={got!r:.60} (expected {want}); "
            "check device.python is a Python 3 and rerun `edgeflow device check`"
        )

    if not isinstance(info, dict):
        raise bad("reply", "an object")
    if not (isinstance(info.get("python"), str) and _VERSION_RE.fullmatch(info["python"])):
        raise bad("python", "a version such as '3.10.13'")
    for key in _PROBE_TEXT:
        if info.get(key) is not None and not isinstance(info[key], str):
            raise bad(key, "a text or null")
    for key in _PROBE_FLAGS:
        if info.get(key) is not None and not isinstance(info[key], bool):
            raise bad(key, "true or false")
    mem = info.get("memory")
    if mem is not None and not (isinstance(mem, dict) and all(v is None or _number(v) for v in mem.values())):
        raise bad("memory", "an object of sizes in MB")
    pkgs = info.get("packages")
    if pkgs is not None and not (
        isinstance(pkgs, dict)
        and all(isinstance(k, str) and (v is None or isinstance(v, str)) for k, v in pkgs.items())
    ):
        raise bad("packages", "an object of package versions")
    providers = info.get("onnxruntime_providers")
    if providers is not None and not (
        isinstance(providers, list) and all(isinstance(x, str) for x in providers)
    ):
        raise bad("onnxruntime_providers", "a list of provider names")
    if info.get("disk_free_mb") is not None and not _number(info["disk_free_mb"]):
        raise bad("disk_free_mb", "a number")
    return info


def python_version(info: dict[str, Any]) -> tuple[int, int]:
    """(major, minor) of a checked probe answer's Python."""
    major, minor = info["python"].split(".")[:2]
    return int(major), int(re.match(r"\d+", minor).group())  # type: ignore[union-attr]


def probe(device: DeviceConfig, python: str | None = None) -> dict[str, Any]:
    """The device agent's probe, run with ``python`` (default: the device venv's), checked
    (:func:`check_probe_reply`)."""
    session = DeviceSession(device, python=python)
    reply = session.client.retrying(
        "probing the device", lambda _: session.call("probe", {"workdir": device.workdir})
    )
    return check_probe_reply(reply, device.host)


def check_device(device: DeviceConfig) -> dict[str, Any]:
    """What `edgeflow device check` reports: the system Python's and (when set up) the venv's view."""
    system = probe(device, python=device.python)
    report: dict[str, Any] = {"host": device.host, "workdir": device.workdir, "system": system}
    try:
        report["venv"] = probe(device)
    except DeviceError as exc:
        report["venv"] = None
        report["venv_error"] = str(exc)
    venv = report["venv"] or {}
    mem = system.get("memory") or {}
    report["summary"] = {
        "python": system.get("python"),
        "python_ok": python_version(system) >= MIN_PYTHON,
        "edgeflow": venv.get("edgeflow"),
        "onnxruntime": (venv.get("packages") or {}).get("onnxruntime"),
        "onnxruntime_providers": venv.get("onnxruntime_providers"),
        "tensorrt": venv.get("tensorrt") or system.get("tensorrt"),
        "gstreamer": venv.get("gstreamer") or system.get("gstreamer"),
        "gst_launch": system.get("gst_launch"),
        "memory_total_mb": mem.get("total_mb"),
        "memory_available_mb": mem.get("available_mb"),
        "swap_total_mb": mem.get("swap_total_mb"),
        "swap_free_mb": mem.get("swap_free_mb"),
        "memory_budget_mb": device.memory_budget_mb,
        "fits_memory_budget": (mem.get("total_mb") or 0) >= device.memory_budget_mb * 0.9,
        "tegrastats": system.get("tegrastats"),
        "jetson_model": system.get("jetson_model"),
        "disk_free_mb": system.get("disk_free_mb"),
        "torch_in_venv": venv.get("torch_importable"),
    }
    return report


DEVICE_LOCK = Path("requirements") / "device.lock"
CONSTRAINTS = "constraints.txt"


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def device_constraints(lock_text: str, wheel_names: list[str]) -> str:
    """pip constraints for the device install: the device lock's pins, a wheelhouse's own wheels'
    versions replacing the lock's for the packages they hold (``name-version-…whl``)."""
    pins: dict[str, str] = {}
    for line in lock_text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, sep, version = line.partition("==")
            if not sep or not version.strip():
                raise DeviceError(f"{DEVICE_LOCK}: {line!r} is not a name==version pin")
            pins[_canonical(name)] = version.strip()
    for wheel in wheel_names:
        parts = wheel[: -len(".whl")].split("-") if wheel.endswith(".whl") else []
        if len(parts) >= 2:
            pins[_canonical(parts[0])] = parts[1]
    return "".join(f"{name}=={version}\n" for name, version in sorted(pins.items()))


def setup_device(
    device: DeviceConfig, wheelhouse: Path | None = None, online: bool = False
) -> dict[str, Any]:
    """Build the wheel, copy it (and ``wheelhouse``'s wheels) to the device, make the venv, install.

    Args:
        device: a remote device config.
        wheelhouse: local folder of wheels for the device's Python and platform (``make device-env``
            builds one for 3.10 / x86_64); with it the device installs offline (``--no-index``).
        online: let the device's pip reach its package index for what the wheelhouse lacks (the
            wheelhouse's wheels are still used first); every dependency is pinned to
            ``requirements/device.lock`` (the wheelhouse's versions where it has the package).
    """
    system = probe(device, python=device.python)
    version = python_version(system)
    if version < MIN_PYTHON:
        raise DeviceError(
            f"device.python {device.python!r} is Python {system['python']}; edgeflow needs >= 3.10 "
            "(JetPack 6 ships 3.10): set device.python"
        )
    if wheelhouse is None and not online:
        raise DeviceError(
            "give --wheelhouse DIR (wheels for the device, e.g. .venv-device/wheelhouse from "
            "`make device-env`) or --online to let the device's pip download"
        )
    session = DeviceSession(device, python=device.python)
    with tempfile.TemporaryDirectory(prefix="edgeflow-setup-") as tmp:
        wheel = build_wheel(Path(tmp))
        files = {wheel.name: wheel}
        if wheelhouse is not None:
            if not Path(wheelhouse).is_dir():
                raise DeviceError(f"--wheelhouse {wheelhouse}: not a folder; `make device-env` builds one")
            for w in sorted(Path(wheelhouse).glob("*.whl")):
                if not w.name.startswith("edgeflow-"):
                    files[w.name] = w
        shas = {name: sha256_file(p) for name, p in files.items()}
        blobs: dict[str, Path | bytes] = {shas[name]: p for name, p in files.items()}
        lock = source_root() / DEVICE_LOCK
        if not lock.is_file():
            raise DeviceError(f"{lock}: missing; the device's pinned dependencies live there")
        constraints = device_constraints(lock.read_text(encoding="utf-8"), sorted(files)).encode()
        shas[CONSTRAINTS] = hashlib.sha256(constraints).hexdigest()
        blobs[shas[CONSTRAINTS]] = constraints
        session.push(blobs)
        tail = LogTail(40)

        def install(_: int) -> dict[str, Any]:
            s = AgentStream(session.client, device.python, "install")
            s.send(
                json.dumps(
                    {
                        "workdir": device.workdir,
                        "venv": device.remote_path(device.venv),
                        "python": device.python,
                        "wheels": shas,
                        "edgeflow_wheel": wheel.name,
                        "constraints": CONSTRAINTS,
                        "find_links": wheelhouse is not None,
                        "offline": not online,
                        "extras": "device",
                    }
                ).encode()
                + b"\n"
            )
            s.close_input()
            return s.result(lambda body: tail(body.partition(b"\t")[2].decode(errors="replace").rstrip()))

        try:
            session.client.retrying("installing the device runtime", install)
        except AgentError as exc:
            raise DeviceError(f"device setup on '{device.host}' failed: {exc}") from None
    after = probe(device)
    if after.get("torch_importable") or after.get("lerobot_importable"):
        log.warning(
            "the device venv can import torch or lerobot: the device runtime is meant to be without them"
        )
    log.info(
        "device %s ready: Python %s, edgeflow %s, onnxruntime %s (%s)",
        device.host,
        after["python"],
        after.get("edgeflow"),
        (after.get("packages") or {}).get("onnxruntime"),
        ", ".join(after.get("onnxruntime_providers") or []),
    )
    return after


def gc_device(device: DeviceConfig, keep_runs: int | None = None, dry_run: bool = False) -> dict[str, Any]:
    """``edgeflow device gc``: free the device's content store (see the agent's ``gc``)."""
    if keep_runs is not None and keep_runs < 0:
        from edgeflow.core.errors import ConfigError

        raise ConfigError(f"--keep-runs must be >= 0, got {keep_runs}")
    session = DeviceSession(device, python=device.python)
    req = {"workdir": device.workdir, "keep_runs": keep_runs, "dry_run": dry_run}
    result = session.client.retrying("cleaning the device store", lambda _: session.call("gc", req))
    log.info(
        "device %s: %s %d blob(s), %.1f MB%s; %d kept; %.1f MB free",
        device.host,
        "would remove" if dry_run else "removed",
        result.get("removed_blobs", 0),
        result.get("freed_bytes", 0) / 1e6,
        f" and {len(result.get('removed_runs') or [])} old run(s)" if keep_runs is not None else "",
        result.get("kept_blobs", 0),
        result.get("free_bytes", 0) / 1e6,
    )
    return result
