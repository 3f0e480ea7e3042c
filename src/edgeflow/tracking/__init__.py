"""MLflow records what ran: one MLflow run per stage execution, plus ``metrics.json`` for DVC.

DVC decides what runs; this module only records. The default store is a SQLite file at the repo
root (``mlflow.db``, absolute URI; :func:`open_store` relocates it first when the clone moved);
``MLFLOW_TRACKING_URI`` overrides it. mlflow is imported lazily
so the device side never needs it.
"""

from edgeflow.tracking.run import (
    StageRun,
    default_tracking_uri,
    git_commit,
    open_store,
    params_hash,
    stage_run,
)

__all__ = ["StageRun", "default_tracking_uri", "git_commit", "open_store", "params_hash", "stage_run"]
