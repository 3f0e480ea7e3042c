"""``edgeflow model``: the engines in the MLflow Model Registry, from the host.

    edgeflow model list                                        registered engines, versions, aliases, tags
    edgeflow model fetch models:/edgeflow-engine@recommended   download one (cached by version), print its folder
    edgeflow model fetch models:/edgeflow-engine/3 --host jetson
                                                               … and send the folder to the device

The device needs neither mlflow nor torch: the host resolves the URI and sends the engine folder
(``<device.workdir>/models/<name>/<version>``); ``edgeflow deploy --engine <that folder>`` runs it
there. On a machine with mlflow, ``edgeflow deploy --engine models:/…`` resolves it itself.
"""

from __future__ import annotations

import argparse
import logging
import subprocess
import tarfile
import tempfile
from pathlib import Path

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "model",
        help="list and fetch engines from the MLflow Model Registry (host side)",
        description="Engines registered in the MLflow Model Registry (the report registers the recommended one).",
    )
    msub = p.add_subparsers(dest="model_command", metavar="ACTION", required=True)
    ls = msub.add_parser("list", help="registered engines: versions, aliases and their tags")
    ls.add_argument("--name", help="only this registered model")
    ls.set_defaults(func=_list)
    f = msub.add_parser("fetch", help="download a registered engine (and send it to a device with --host)")
    f.add_argument("uri", help="models:/<name>/<version> or models:/<name>@<alias>")
    f.add_argument(
        "--cache-dir",
        help="where versions are kept (default $EDGEFLOW_MODEL_CACHE, else ~/.cache/edgeflow/models)",
    )
    f.add_argument("--host", help="SSH host alias of the device to send the engine folder to")
    f.add_argument("--params", default="params.yaml", help="params file with the device section (for --host)")
    f.add_argument("--ssh-config", help="ssh config file (overrides device.ssh_config)")
    f.add_argument(
        "--allow-unverified",
        action="store_true",
        help="fetch a version that has no edgeflow.digest tag (its files cannot be checked; logged)",
    )
    f.set_defaults(func=_fetch)


def _list(args: argparse.Namespace) -> int:
    from edgeflow.core.optional import require

    require("mlflow", "listing registered models")
    import mlflow

    from edgeflow.tracking.run import default_tracking_uri, open_store

    client = mlflow.MlflowClient(tracking_uri=open_store())
    models = [m for m in client.search_registered_models() if not args.name or m.name == args.name]
    if not models:
        print(
            f"no registered models in {default_tracking_uri()} (dvc repro report registers the recommended engine)"
        )
        return 0
    for m in models:
        aliases = {v: a for a, v in (m.aliases or {}).items()}
        print(m.name)
        for v in sorted(client.search_model_versions(f"name = '{m.name}'"), key=lambda v: int(v.version)):
            tags = {k: t for k, t in (v.tags or {}).items() if not k.startswith("edgeflow.")}
            alias = f" @{aliases[v.version]}" if v.version in aliases else ""
            keys = ("precision", "backend", "latency_p50_ms", "fidelity_worst_dim_max_pct", "success")
            shown = "  ".join(f"{k}={tags[k]}" for k in keys if k in tags)
            print(f"  version {v.version}{alias}  {shown}")
    return 0


def _fetch(args: argparse.Namespace) -> int:
    from edgeflow.tracking.models import is_model_uri, resolve_model_uri

    if not is_model_uri(args.uri):
        from edgeflow.core.errors import ConfigError

        raise ConfigError(f"{args.uri}: expected models:/<name>/<version> or models:/<name>@<alias>")
    folder = resolve_model_uri(args.uri, cache_dir=args.cache_dir, allow_unverified=args.allow_unverified)
    if not args.host:
        print(folder)
        return 0
    remote = send_folder(folder, args)
    print(remote)
    log.info("on the device: edgeflow deploy --engine %s", remote)
    return 0


def send_folder(folder: Path, args: argparse.Namespace) -> str:
    """Copy ``folder`` to ``<device.workdir>/models/<name>/<version>`` on the device (tar over ssh, unpacked
    aside and renamed into place, so a cut connection leaves no half folder); returns the remote path."""
    from edgeflow.remote.cli import _device
    from edgeflow.remote.ssh import DeviceError, SshClient, classify_ssh_failure, remote_word

    device = _device(argparse.Namespace(params=args.params, host=args.host, ssh_config=args.ssh_config))
    client = SshClient(device)
    name, version = folder.parent.name, folder.name
    dest = f"{device.workdir.rstrip('/')}/models/{name}/{version}"
    tmp = f"{dest}.tmp"
    # remote_word: quoted, but a leading ~/ (device.workdir: ~/edgeflow) stays the login's home
    q_tmp, q_dest = remote_word(tmp), remote_word(dest)
    script = (
        f"set -e; rm -rf {q_tmp}; mkdir -p {q_tmp}; tar -x -C {q_tmp}; rm -rf {q_dest}; mv {q_tmp} {q_dest}"
    )
    with tempfile.TemporaryFile() as buf:
        with tarfile.open(fileobj=buf, mode="w") as tar:
            for p in sorted(folder.iterdir()):
                tar.add(p, arcname=p.name)
        buf.seek(0)
        proc = subprocess.run(client.command(["sh", "-c", script]), stdin=buf, capture_output=True)
    if proc.returncode != 0:
        err = proc.stderr.decode(errors="replace")
        exc = classify_ssh_failure(device.host, err) if proc.returncode == 255 else None
        if isinstance(exc, DeviceError):
            raise exc
        last = next(
            (ln.strip() for ln in reversed(err.splitlines()) if ln.strip()), f"exit {proc.returncode}"
        )
        raise DeviceError(
            f"sending {folder} to {device.host}:{dest} failed ({last}); check the device and retry"
        )
    return dest
