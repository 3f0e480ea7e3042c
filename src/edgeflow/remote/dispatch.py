"""Run a device-bound stage on the device, so that DVC sees an ordinary local stage.

``edgeflow.stage.stage_main`` calls :func:`maybe_run_on_device` for device-bound stages. When
``device.kind`` is ``ssh`` it:

1. reads the stage's ``deps`` and ``outs`` from ``dvc.yaml`` (DVC's own parser: matrix items and
   ``${}`` resolved);
2. sends the run's tree — ``params.yaml``, the ``edgeflow`` package this process runs (which holds
   the stage modules), the stage script when the stage is one, and the data deps — into the device's content store (blobs the device holds are skipped by
   sha256; a partial blob resumes at its size);
3. runs the same stage there (``python -m <module>``, or the same script) with the device venv's Python, ``EDGEFLOW_ON_DEVICE=1`` (so it
   runs in place) and ``EDGEFLOW_TRACKING=0``, under a supervisor that outlives a dropped connection,
   and streams its log here with a ``[device] `` prefix;
4. fetches each out into a temporary sibling (``artifacts/.tmp-<name>-remote-<pid>``), checks every
   file against the remote manifest's sha256 and that nothing else is there, then renames it into
   place — an out is either the verified whole or untouched;
5. records the host's MLflow run for the stage with the returned ``metrics.json``.

All of it runs holding one device of the pool ``device.hosts`` (or ``[device.host]``), so concurrent
stages never share a device (:mod:`edgeflow.remote.pool`).

Transient SSH failures are retried with backoff at every step; each step resumes.
"""

from __future__ import annotations

import argparse
import logging
import os
import secrets
import shlex
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import edgeflow
from edgeflow.core.artifacts import (
    MANIFEST,
    clean_stale_tmp,
    read_json,
    sha256_file,
    swap_into_place,
    verify_manifest,
)
from edgeflow.core.config import from_dict, read_params, to_dict
from edgeflow.core.entry import main_module
from edgeflow.core.errors import ConfigError, DataError, disk_full_error
from edgeflow.core.sections import DeviceConfig
from edgeflow.remote.session import DeviceSession, LogTail, blob_index
from edgeflow.remote.ssh import DeviceUnreachable, RemoteStageError
from edgeflow.remote.untrusted import check_listing, check_remote_manifest, safe_member

log = logging.getLogger("edgeflow.remote")

ON_DEVICE_ENV = "EDGEFLOW_ON_DEVICE"
# Environment variables forwarded to the remote stage when set here.
_FORWARD_ENV = ("EDGEFLOW_LOG_LEVEL", "OMP_NUM_THREADS", "DVC_EXP_NAME")


@dataclass(frozen=True)
class StageSpec:
    """What a DVC stage reads and writes, as dvc.yaml says (paths relative to the repo root)."""

    # DVC's address of the stage, matrix item included (build-engine@int8).
    address: str
    # Its resolved command.
    cmd: str
    # dvc.yaml deps (files or folders).
    deps: tuple[str, ...]
    # dvc.yaml outs (each a folder the stage frame writes atomically, with a manifest).
    outs: tuple[str, ...]


def device_config(cfg: Any, params_path: str | os.PathLike[str]) -> DeviceConfig:
    """The stage's ``device`` section: from its config if it reads one, else from params.yaml."""
    dev = getattr(cfg, "device", None)
    if isinstance(dev, DeviceConfig):
        return dev
    params = read_params(params_path)
    return from_dict(DeviceConfig, params.get("device") or {}, prefix="device")


def maybe_run_on_device(stage: str, cfg: Any, args: argparse.Namespace) -> bool:
    """Run the stage on the remote device if ``device.kind`` says so; False when it runs here."""
    if os.environ.get(ON_DEVICE_ENV) == "1":
        return False
    device = device_config(cfg, args.params)
    if not device.is_remote:
        return False
    run_on_device(stage, cfg, device, params_path=Path(args.params), argv=sys.argv)
    return True


def find_stage(stage: str, argv: list[str], root: Path) -> StageSpec:
    """The dvc.yaml stage this process is (matched by name, then by its command's arguments)."""
    try:
        from dvc.repo import Repo
    except ImportError as exc:  # the host side always has DVC
        raise ConfigError(f"running {stage} on a remote device needs DVC on the host ({exc})") from exc
    if not (root / "dvc.yaml").is_file():
        raise ConfigError(
            f"{root}/dvc.yaml not found: run device-bound stages from the repo root (dvc repro)"
        )
    repo = Repo(str(root))
    try:
        found = [s for s in repo.index.stages if s.name == stage or s.name.startswith(f"{stage}@")]
    finally:
        repo.close()
    if not found:
        raise ConfigError(f"stage {stage!r} is not in dvc.yaml; stages: add it before running it on a device")
    if len(found) > 1:
        asked = [a for a in argv[1:] if a != "--allow-unverified"]
        mine = [s for s in found if command_args(s.cmd or "") == asked]
        if len(mine) != 1:
            raise ConfigError(
                f"cannot tell which of {', '.join(s.addressing for s in found)} this is "
                f"(arguments {argv[1:]}); run it through dvc repro"
            )
        found = mine
    s = found[0]
    return StageSpec(
        address=s.addressing,
        cmd=s.cmd,
        deps=tuple(d.def_path for d in s.deps),
        outs=tuple(o.def_path for o in s.outs),
    )


def command_args(cmd: str) -> list[str]:
    """The arguments a stage command gives its stage: what follows ``python -m <module>`` or
    ``python <script>``."""
    words = shlex.split(cmd)
    return words[3:] if words[1:2] == ["-m"] else words[2:]


def entry_point(argv: list[str], root: Path) -> tuple[list[str], Path | None]:
    """How the device starts this same stage: ``["-m", module]`` when this process runs a module
    (the module travels with the package), else ``[script]`` and the script to send."""
    module = main_module()
    if module:
        return ["-m", module], None
    script = _inside(argv[0], root)
    return [script.relative_to(root.resolve()).as_posix()], script


def _inside(path: str, root: Path) -> Path:
    p = (root / path).resolve()
    if not p.is_relative_to(root.resolve()):
        raise ConfigError(f"{path}: outside the repo; a remote stage can only read and write inside it")
    return p


def build_tree(
    spec: StageSpec, script: Path | None, params_path: Path, root: Path
) -> dict[str, Path | bytes]:
    """Run-relative path → local file (data) or bytes (code, params) of everything the device needs.

    Code and params are read once, here: what the device runs is this snapshot even if someone edits
    the checkout meanwhile.
    """
    tree: dict[str, Path | bytes] = {"params.yaml": params_path.read_bytes()}
    # The code: the edgeflow package this very process runs (whatever dvc.yaml lists of it), and the
    # script when the stage is one (a stage module is part of the package).
    pkg = Path(edgeflow.__file__).resolve().parent
    for p in sorted(pkg.rglob("*")):
        if p.is_file() and "__pycache__" not in p.parts and p.suffix not in (".pyc", ".pyo"):
            tree[f"src/edgeflow/{p.relative_to(pkg).as_posix()}"] = p.read_bytes()
    if script is not None:
        tree[script.relative_to(root.resolve()).as_posix()] = script.read_bytes()
    outs = [_inside(o, root) for o in spec.outs]
    for dep in spec.deps:
        if dep.startswith("src/") or dep == "params.yaml":
            continue
        p = _inside(dep, root)
        if any(p == o or p.is_relative_to(o) for o in outs):
            continue
        rel = p.relative_to(root.resolve()).as_posix()
        if rel in tree:
            continue
        if p.is_file():
            tree[rel] = p
        elif p.is_dir():
            for f in sorted(p.rglob("*")):
                if f.is_file() and "__pycache__" not in f.parts:
                    tree[f.relative_to(root.resolve()).as_posix()] = f
        else:
            raise DataError(f"{dep}: dependency of {spec.address} is missing; run its producing stage first")
    return tree


def _slug(address: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in address)


class _DeviceDown(Exception):
    """The device could not be reached before anything was sent to it (the pool may try another)."""

    def __init__(self, error: DeviceUnreachable) -> None:
        super().__init__(str(error))
        self.error = error


def run_on_device(stage: str, cfg: Any, device: DeviceConfig, *, params_path: Path, argv: list[str]) -> None:
    """Take a free device of ``device.pool`` (:mod:`edgeflow.remote.pool`: one stage per device at a
    time), then send, run, fetch, verify and promote one stage execution on it (see module docs).

    Failover: a device that cannot be reached at all (every retry of the first connection failed,
    before anything was sent) is skipped and the next free device of the pool is taken; the stage
    fails with that device's one line only when every device of the pool was unreachable. A device
    that fails later (mid-run) is not failed over: the stage may have run there."""
    from edgeflow.remote.pool import take_device

    down: list[str] = []
    while True:
        with take_device(device, stage, exclude=down) as taken:
            try:
                _run_on_device(stage, cfg, taken, params_path=params_path, argv=argv)
                return
            except _DeviceDown as exc:
                down.append(taken.host)
                if len(down) >= len(device.pool):
                    raise exc.error from None
                log.warning(
                    "%s: device %s is unreachable (%s); trying the next device of the pool",
                    stage,
                    taken.host,
                    exc,
                )


def _run_on_device(stage: str, cfg: Any, device: DeviceConfig, *, params_path: Path, argv: list[str]) -> None:
    from edgeflow.tracking import stage_run
    from edgeflow.tracking.models import log_stage_models

    root = Path.cwd()
    entry, script = entry_point(argv, root)
    spec = find_stage(stage, argv, root)
    params = to_dict(cfg)
    paths = params.get("paths", {})
    if str(paths.get("artifacts", "artifacts")).startswith("/"):
        raise ConfigError("paths.artifacts must be relative to run stages on a remote device")
    experiment = params.get("base", {}).get("experiment", "edgeflow")
    started = time.time()
    tree = build_tree(spec, script, params_path, root)
    rel_to_sha, blobs = blob_index(tree)
    data_inputs = {
        d: root / d for d in spec.deps if not d.startswith(("src/", "stages/")) and d != "params.yaml"
    }
    session = DeviceSession(device)
    outs = [Path(o) for o in spec.outs]
    staging: dict[Path, Path] = {}
    try:
        with stage_run(spec.address, experiment=experiment, params=params, inputs=data_inputs) as tracker:
            tracker.set_tags({"device.kind": device.kind, "device.host": device.host})
            log.info("running %s on device %s", spec.address, device.host)
            try:
                session.push(blobs)
            except DeviceUnreachable as exc:
                if session.bytes_sent:
                    raise
                raise _DeviceDown(exc) from None
            pushed = time.time()
            run_name = f"{_slug(spec.address)}-{time.strftime('%Y%m%dT%H%M%S')}-{secrets.token_hex(4)}"
            run_dir = f"{device.workdir.rstrip('/')}/runs/{run_name}"
            env = {ON_DEVICE_ENV: "1", "EDGEFLOW_TRACKING": "0", "PYTHONUNBUFFERED": "1"}
            env.update({k: os.environ[k] for k in _FORWARD_ENV if k in os.environ})
            remote_argv = [
                device.venv_python,
                *entry,
                "--params",
                "params.yaml",
                *_item_args(argv),
            ]
            tail = LogTail()
            status = session.run_stage(
                {
                    "workdir": device.workdir,
                    "run": run_name,
                    "stage_prefix": f"{_slug(spec.address)}-",
                    "tree": rel_to_sha,
                    "argv": remote_argv,
                    "env": env,
                    "keep_runs": device.keep_runs,
                    "outs": list(spec.outs),
                    "timeout_s": device.stage_timeout_s,
                    # The device stops the stage once no host has followed it this long.
                    "device": device.host,
                    "orphan_timeout_s": device.orphan_after_s,
                },
                tail,
            )
            ran = time.time()
            if status.get("timed_out"):
                for line in list(tail.lines)[-6:]:
                    log.error("[device] %s", line)
                raise RemoteStageError(
                    f"{spec.address} ran past device.stage_timeout_s={device.stage_timeout_s:g} s on device "
                    f"'{device.host}' and was stopped; raise device.stage_timeout_s if it is only slow "
                    f"(remote run folder: {run_dir})"
                )
            if status.get("orphaned"):
                raise RemoteStageError(
                    f"{spec.address} was stopped on device '{device.host}': no host followed it for "
                    f"{device.orphan_after_s:g} s (device.orphan_timeout_s), or another stage took the device "
                    f"after this host lost it; rerun (remote run folder: {run_dir})"
                )
            if status.get("returncode") != 0:
                for line in list(tail.lines)[-12:]:
                    log.error("[device] %s", line)
                raise RemoteStageError(
                    f"{spec.address} failed on device '{device.host}' (exit {status.get('returncode')}): "
                    f"{tail.last_error()} (remote run folder: {run_dir})"
                )
            listing = status.get("outputs") or session.list_outputs(run_dir, list(spec.outs))
            for out in outs:
                clean_stale_tmp(out)
                staging[out] = out.parent / f".tmp-{out.name}-remote-{os.getpid()}"
            _fetch_verified(session, run_dir, spec, listing, staging)
            manifests = {out: read_json(staging[out] / MANIFEST) for out in outs}
            for out in outs:
                _promote(staging.pop(out), out)
                log_stage_models(tracker, spec.address, out)  # engines as MLflow models, host side
            for out, manifest in manifests.items():
                if (out / "metrics.json").is_file():
                    tracker.log_metrics(read_json(out / "metrics.json"))
                versions = manifest.get("versions", {})
                tracker.set_tags(
                    {
                        "device.python": str(versions.get("python", "")),
                        "device.hostname": str(manifest.get("host", {}).get("hostname", "")),
                    }
                )
            done = time.time()
            tracker.log_metrics(
                {
                    "remote": {
                        "send_s": pushed - started,
                        "run_s": ran - pushed,
                        "fetch_s": done - ran,
                        "sent_bytes": session.bytes_sent,
                        "fetched_bytes": session.bytes_fetched,
                        "ssh_retries": session.client.retries_used,
                    }
                }
            )
            log.info(
                "%s done on %s: sent %.1f MB, fetched %.1f MB, %d retr%s, %.1f s",
                spec.address,
                device.host,
                session.bytes_sent / 1e6,
                session.bytes_fetched / 1e6,
                session.client.retries_used,
                "y" if session.client.retries_used == 1 else "ies",
                done - started,
            )
    finally:
        for tmp in staging.values():
            shutil.rmtree(tmp, ignore_errors=True)


def _item_args(argv: list[str]) -> list[str]:
    """The stage's own arguments minus ``--params`` (the device gets params.yaml at its root)."""
    out, skip = [], False
    for a in argv[1:]:
        if skip:
            skip = False
            continue
        if a == "--params":
            skip = True
            continue
        if a.startswith("--params="):
            continue
        out.append(a)
    return out


def _fetch_verified(
    session: DeviceSession, run_dir: str, spec: StageSpec, listing: Any, staging: dict[Path, Path]
) -> None:
    """Fetch every out into its staging folder and check it against the remote manifest.

    The listing and the manifest come from the device, an untrusted peer: names, sizes and the
    manifest's file list are checked (:mod:`edgeflow.remote.untrusted`) before anything is written,
    every destination resolves inside its staging folder, and the frames must be exactly the files
    asked for (:func:`edgeflow.remote.session.receive_files`).
    """
    host = session.device.host
    checked = check_listing(listing, spec.outs, host)
    need = sum(sum(e["files"].values()) for e in checked.values())
    first = next(iter(staging.values()))
    first.parent.mkdir(parents=True, exist_ok=True)
    if need + (16 << 20) > shutil.disk_usage(first.parent).free:
        raise disk_full_error(first, need_bytes=need + (16 << 20))
    for out_rel in spec.outs:
        entry = checked[out_rel]
        dest = staging[Path(out_rel)]
        files = {
            f"{out_rel}/{rel}": (size, safe_member(dest, rel, host)) for rel, size in entry["files"].items()
        }
        manifest_key = f"{out_rel}/{MANIFEST}"
        for attempt in range(2):
            # The manifest first: it must be the one listed before its file list is believed.
            session.pull(run_dir, {manifest_key: files[manifest_key]})
            if sha256_file(dest / MANIFEST) != entry["manifest_sha256"]:
                bad = [MANIFEST]
            else:
                try:
                    manifest = read_json(dest / MANIFEST)
                except (ValueError, UnicodeDecodeError):
                    manifest = None
                check_remote_manifest(manifest, entry["files"], out_rel, host)
                session.pull(run_dir, files)
                bad = verify_manifest(dest)
            if not bad:
                break
            if attempt == 0:  # damaged in transit? fetch those files once more from scratch
                log.warning(
                    "%s: %d file(s) failed the sha256 check (%s); fetching them again",
                    out_rel,
                    len(bad),
                    bad[0],
                )
                for rel in bad:
                    (dest / rel).unlink(missing_ok=True)
                continue
            raise DataError(
                f"{out_rel}/{bad[0]} from device '{host}' does not match the sha256 in its "
                f"remote manifest ({len(bad)} file(s)); the device copy is corrupt — nothing was written to "
                "artifacts/; rerun the stage"
            )


def _promote(tmp: Path, out: Path) -> None:
    """Rename the verified staging folder into place (the old out, if any, goes aside first)."""
    swap_into_place(tmp, out, note="verified against the device's manifest")
