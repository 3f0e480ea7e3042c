"""``edgeflow ui``: print the links into this clone's MLflow store, then serve its UI.

    edgeflow ui                  # links, then mlflow ui on 127.0.0.1:5000 (Ctrl-C stops it)
    edgeflow ui --no-serve       # the links only (the UI already runs, or another machine serves it)

The links are the pipeline experiment's runs, the report stage's run (its report.html is an
artifact there) and the registered engines, all in the "Model training" layout; they are the same
addresses the report's numbers link to (``report.mlflow_ui_url``). The store is the clone's own
``mlflow.db`` (or ``MLFLOW_TRACKING_URI``); when it holds no run yet the command says so.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from urllib.parse import urlsplit


def links(base: str, params_path: str = "params.yaml") -> list[tuple[str, str]]:
    """(what, URL) of the pipeline's pages in the MLflow UI at ``base``; [] when the store has no run."""
    import mlflow

    from edgeflow.core.config import read_params
    from edgeflow.tracking.run import UI_TRAINING_VIEW, open_store, ui_url

    params = read_params(params_path)
    name = params.get("base", {}).get("experiment", "edgeflow")
    client = mlflow.MlflowClient(tracking_uri=open_store())
    exp = client.get_experiment_by_name(name)
    if exp is None or not client.search_runs([exp.experiment_id], max_results=1):
        return []
    out = [(f"runs of experiment {name!r}", ui_url(base, exp.experiment_id))]
    report_run = Path(params.get("paths", {}).get("artifacts", "artifacts"), "report", "mlflow_run.json")
    if report_run.is_file():
        run_id = json.loads(report_run.read_text()).get("run_id")
        try:
            client.get_run(run_id)
            out.append(
                (
                    "the report's run (report.html among its artifacts)",
                    ui_url(base, exp.experiment_id, run_id),
                )
            )
        except Exception:  # a run of another store: no link rather than a dead one
            pass
    for m in client.search_registered_models():
        out.append((f"registered model {m.name}", f"{base.rstrip('/')}/#/models/{m.name}?{UI_TRAINING_VIEW}"))
    return out


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ui", help="print the links into this clone's MLflow store and start its UI")
    p.add_argument("--params", default="params.yaml", help="params file (experiment name, artifacts root)")
    p.add_argument("--host", default=None, help="address to serve on (default: that of report.mlflow_ui_url)")
    p.add_argument("--port", type=int, default=None, help="port (default: that of report.mlflow_ui_url)")
    p.add_argument("--no-serve", action="store_true", help="print the links only")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from edgeflow.core.config import read_params
    from edgeflow.core.optional import require
    from edgeflow.tracking.run import open_store

    require("mlflow", "edgeflow ui")
    configured = read_params(args.params).get("report", {}).get("mlflow_ui_url", "http://127.0.0.1:5000")
    parts = urlsplit(configured)
    host = args.host or parts.hostname or "127.0.0.1"
    port = args.port or parts.port or 5000
    base = f"{parts.scheme or 'http'}://{host}:{port}"
    uri = open_store()
    found = links(base, args.params)
    print(f"MLflow store: {uri}")
    if not found:
        print("  no run of this pipeline in it yet: `dvc repro` (or `make run`) records one per stage")
    for what, url in found:
        print(f"  {what}: {url}")
    if args.no_serve:
        return 0
    print(f"serving the UI at {base} (Ctrl-C stops it)", flush=True)
    cmd = [
        sys.executable,
        "-m",
        "mlflow",
        "ui",
        "--backend-store-uri",
        uri,
        "--host",
        host,
        "--port",
        str(port),
    ]
    try:
        return subprocess.run(cmd, check=False).returncode
    except KeyboardInterrupt:
        return 0
