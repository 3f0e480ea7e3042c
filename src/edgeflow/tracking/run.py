"""One MLflow run per stage execution, tagged so a run can be traced back to code, data and params."""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import os
import subprocess
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from edgeflow.core.artifacts import sha256_tree, write_json

log = logging.getLogger(__name__)

METRICS_FILE = "metrics.json"


def repo_root(start: str | os.PathLike[str] | None = None) -> Path:
    """The folder holding ``dvc.yaml`` at or above ``start`` (default: cwd)."""
    here = Path(start or os.getcwd()).resolve()
    for p in (here, *here.parents):
        if (p / "dvc.yaml").exists() or (p / ".dvc").is_dir():
            return p
    return here


def default_tracking_uri(root: str | os.PathLike[str] | None = None) -> str:
    """``MLFLOW_TRACKING_URI`` if set, else ``sqlite:///<repo>/mlflow.db`` (absolute)."""
    env = os.environ.get("MLFLOW_TRACKING_URI")
    if env:
        return env
    return f"sqlite:///{repo_root(root) / 'mlflow.db'}"


def relocate_store(db: str | os.PathLike[str], root: str | os.PathLike[str]) -> int:
    """Point a clone's own MLflow store at its own ``mlartifacts/`` after the clone moved or was copied.

    MLflow stores each experiment's artifact location (and each run's artifact URI) as an absolute
    path; a clone copied with ``cp -a`` or moved would otherwise write its runs' artifacts into the
    original clone. Every location of the form ``file://<elsewhere>/mlartifacts[/…]`` in the store at
    ``db`` is rewritten to ``<root>/mlartifacts[/…]``. Returns the number of rows changed.
    """
    import sqlite3

    db = Path(db)
    if not db.is_file():
        return 0
    new = (Path(root).resolve() / "mlartifacts").as_uri()
    changed = 0
    con = sqlite3.connect(str(db), timeout=30)
    try:
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        if "experiments" not in tables:
            return 0
        olds = set()
        for (loc,) in con.execute("SELECT artifact_location FROM experiments"):
            if isinstance(loc, str) and loc.startswith("file://") and "/mlartifacts" in loc:
                base = loc[: loc.index("/mlartifacts") + len("/mlartifacts")]
                if base != new:
                    olds.add(base)
        columns = [
            ("experiments", "artifact_location"),
            ("runs", "artifact_uri"),
            ("logged_models", "artifact_location"),
        ]
        with con:
            for old in sorted(olds):
                for table, col in columns:
                    if table not in tables:
                        continue
                    cur = con.execute(
                        f"UPDATE {table} SET {col} = ? || substr({col}, ?) WHERE {col} = ? OR substr({col}, 1, ?) = ?",
                        (new, len(old) + 1, old, len(old) + 1, old + "/"),
                    )
                    changed += cur.rowcount
        if changed:
            log.info(
                "MLflow store %s: artifact locations moved to %s (%d rows; the clone moved)", db, new, changed
            )
    finally:
        con.close()
    return changed


def git_commit(root: str | os.PathLike[str] | None = None) -> str:
    """HEAD's commit hash, ``+dirty`` when the tree has changes; ``unknown`` outside git."""
    cwd = str(repo_root(root))
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=cwd,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def dvc_experiment_name() -> str | None:
    """The DVC experiment being run, when inside ``dvc exp run`` (DVC sets ``DVC_EXP_NAME``)."""
    return os.environ.get("DVC_EXP_NAME") or None


def params_hash(params: Mapping[str, Any]) -> str:
    """A stable short hash of resolved params."""
    blob = json.dumps(params, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, f"{key}."))
        else:
            out[key] = v
    return out


@dataclass
class StageRun:
    """Handle on the stage's MLflow run and its ``metrics.json``."""

    stage: str
    metrics: dict[str, float] = field(default_factory=dict)
    run_id: str | None = None
    _client: Any = None

    def log_metrics(self, metrics: Mapping[str, Any], step: int | None = None) -> None:
        """Log numeric metrics (nested dicts are flattened with '.'). ``step`` for curves.

        Without ``step``, values are also kept for ``metrics.json`` (the final metrics).
        """
        flat = {
            k: float(v)
            for k, v in _flatten(metrics).items()
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))
        }
        if step is None:
            self.metrics.update(flat)
        if self._client is not None and flat:
            self._client.log_metrics(flat, step=step)

    def log_artifact(self, path: str | os.PathLike[str]) -> None:
        """Attach a small file (a plot, a table) to the MLflow run."""
        if self._client is not None:
            self._client.log_artifact(str(path))

    def set_tags(self, tags: Mapping[str, str]) -> None:
        if self._client is not None:
            self._client.set_tags(dict(tags))

    def write_metrics(self, path: str | os.PathLike[str]) -> None:
        """Write the final metrics as ``metrics.json`` now (the stage frame does, before it publishes
        its output, so the MLflow run can end only after the output is in place)."""
        write_json(path, _nest(self.metrics))


def _tracking_enabled() -> bool:
    return os.environ.get("EDGEFLOW_TRACKING", "1") not in ("0", "false", "off")


@contextlib.contextmanager
def stage_run(
    stage: str,
    *,
    experiment: str,
    params: Mapping[str, Any],
    inputs: Mapping[str, str | os.PathLike[str]] | None = None,
    metrics_path: str | os.PathLike[str] | None = None,
    run_name: str | None = None,
) -> Iterator[StageRun]:
    """Open an MLflow run for one stage execution; write ``metrics.json`` when the body succeeds.

    Args:
        stage: DVC stage name (``build-engine@int8``); recorded as the ``stage`` tag.
        experiment: MLflow experiment name.
        params: the resolved config sections; logged flattened, hashed into ``params_hash``.
        inputs: name → path of inputs; each one's content hash becomes an ``input.<name>`` tag.
        metrics_path: where the final metrics JSON goes (inside the stage's output folder).
        run_name: MLflow run name (default: the stage name).

    ``EDGEFLOW_TRACKING=0`` turns MLflow off (metrics.json is still written).
    """
    tags = {
        "stage": stage.split("@")[0],
        "stage_item": stage,
        "git_commit": git_commit(),
        "params_hash": params_hash(params),
    }
    if exp := dvc_experiment_name():
        tags["dvc_experiment"] = exp
    for name, p in (inputs or {}).items():
        if Path(p).exists():
            tags[f"input.{name}"] = sha256_tree(p)[:16]
    handle = StageRun(stage=stage)
    active = None
    if _tracking_enabled():
        import mlflow  # lazy: host side only

        if not os.environ.get("MLFLOW_TRACKING_URI"):  # the clone's own store: keep it the clone's
            relocate_store(repo_root() / "mlflow.db", repo_root())
        mlflow.set_tracking_uri(default_tracking_uri())
        if mlflow.get_experiment_by_name(experiment) is None:
            artifacts = repo_root() / "mlartifacts"
            mlflow.create_experiment(experiment, artifact_location=artifacts.as_uri())
        mlflow.set_experiment(experiment)
        active = mlflow.start_run(run_name=run_name or stage, tags=tags)
        flat = {k: str(v)[:500] for k, v in _flatten(params).items()}
        items = list(flat.items())
        for i in range(0, len(items), 100):  # MLflow caps a batch at 100 params
            mlflow.log_params(dict(items[i : i + 100]))
        handle._client = mlflow
        handle.run_id = active.info.run_id
    ok = False
    try:
        yield handle
        ok = True
    finally:
        if metrics_path is not None and ok:
            write_json(metrics_path, _nest(handle.metrics))
        if active is not None:
            import mlflow

            mlflow.end_run(status="FINISHED" if ok else "FAILED")


def _nest(flat: Mapping[str, float]) -> dict[str, Any]:
    """``{"a.b": 1}`` → ``{"a": {"b": 1}}`` (DVC shows nested metrics as dotted columns)."""
    out: dict[str, Any] = {}
    for key, v in sorted(flat.items()):
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):  # "a" and "a.b" both set: keep the scalar under "a._"
                node[part] = nxt = {"_": nxt}
            node = nxt
        node[parts[-1]] = v
    return out
