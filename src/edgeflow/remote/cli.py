"""``edgeflow device``: reach the device that device-bound stages run on.

    edgeflow device check [--json]                 what the device has (Python, edgeflow, ONNX Runtime
                                                   providers, TensorRT, GStreamer, memory, swap, tegrastats)
    edgeflow device setup [--wheelhouse DIR | --online]
                                                   build edgeflow's wheel, copy it, make the device venv
                                                   with only the `device` extra (no torch, no lerobot)
    edgeflow device gc [--keep-runs N] [--dry-run] free the device's content store: inputs no kept run
                                                   uses, abandoned partial transfers, old runs

Both read the ``device`` section of params.yaml (``--params``); ``--host`` and ``--ssh-config``
override it, e.g. ``edgeflow device check --host jetson`` before switching the pipeline to
``device=jetson``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("device", help="check and set up the remote device (SSH) for device-bound stages")
    dsub = p.add_subparsers(dest="device_command", metavar="ACTION", required=True)
    for name, helptext in (
        ("check", "report what the device has"),
        ("setup", "install the device runtime (venv with edgeflow[device]) on the device"),
        ("gc", "free the device's content store (blobs no kept run uses; old runs with --keep-runs)"),
    ):
        c = dsub.add_parser(name, help=helptext)
        c.add_argument("--params", default="params.yaml", help="params file with the device section")
        c.add_argument("--host", help="SSH host alias (overrides device.host; implies device.kind=ssh)")
        c.add_argument("--ssh-config", help="ssh config file (overrides device.ssh_config)")
        if name == "check":
            c.add_argument("--json", action="store_true", help="print the full report as JSON")
            c.set_defaults(func=_check)
        elif name == "gc":
            c.add_argument(
                "--keep-runs", type=int, help="also delete finished runs beyond the newest N per stage"
            )
            c.add_argument("--dry-run", action="store_true", help="say what would go, delete nothing")
            c.set_defaults(func=_gc)
        else:
            c.add_argument(
                "--wheelhouse", help="folder of device wheels to install offline (make device-env)"
            )
            c.add_argument(
                "--online", action="store_true", help="let the device's pip download what is missing"
            )
            c.set_defaults(func=_setup)


def _device(args: argparse.Namespace):
    from pathlib import Path

    from edgeflow.core.config import from_dict, read_params
    from edgeflow.core.errors import ConfigError
    from edgeflow.core.sections import DeviceConfig

    section = (
        read_params(args.params).get("device", {}) if Path(args.params).exists() or not args.host else {}
    )
    dev = from_dict(DeviceConfig, section, prefix="device")
    changes = {}
    if args.host:
        changes.update(kind="ssh", host=args.host, hosts=[])
    if args.ssh_config:
        changes["ssh_config"] = args.ssh_config
    try:
        dev = dataclasses.replace(dev, **changes) if changes else dev
    except ValueError as exc:
        raise ConfigError(f"device: {exc}") from exc
    if not dev.is_remote:
        raise ConfigError(
            "device.kind is local: nothing to check; give --host ALIAS or compose with device=jetson"
        )
    if not dev.host:
        raise ConfigError(
            f"device.hosts is a pool of {len(dev.pool)} devices ({', '.join(dev.pool)}): give each one "
            "with --host ALIAS (e.g. for h in "
            + " ".join(dev.pool)
            + "; do edgeflow device check --host $h; done)"
        )
    return dev


def _check(args: argparse.Namespace) -> int:
    from edgeflow.remote.provision import check_device

    report = check_device(_device(args))
    if args.json:
        print(json.dumps(report, indent=2, sort_keys=True))
        return 0
    width = max(len(k) for k in report["summary"])
    print(f"device {report['host']} (workdir {report['workdir']})")
    for key, value in report["summary"].items():
        print(f"  {key:<{width}}  {value if value is not None else '-'}")
    if report.get("venv_error"):
        print(f"  venv: {report['venv_error']}")
    return 0 if report["summary"]["python_ok"] else 1


def _setup(args: argparse.Namespace) -> int:
    from pathlib import Path

    from edgeflow.remote.provision import setup_device

    info = setup_device(
        _device(args), wheelhouse=Path(args.wheelhouse) if args.wheelhouse else None, online=args.online
    )
    print(
        json.dumps(
            {
                k: info.get(k)
                for k in (
                    "python",
                    "python_executable",
                    "edgeflow",
                    "onnxruntime_providers",
                    "torch_importable",
                    "lerobot_importable",
                )
            },
            indent=2,
        )
    )
    return 0


def _gc(args: argparse.Namespace) -> int:
    from edgeflow.remote.provision import gc_device

    result = gc_device(_device(args), keep_runs=args.keep_runs, dry_run=args.dry_run)
    print(json.dumps(result, indent=2, sort_keys=True))
    return 0
