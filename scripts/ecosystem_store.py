"""Build a small MLflow store and artifacts root for the ecosystem screenshots (results/ecosystem/).

    MLFLOW_TRACKING_URI=sqlite:////tmp/eco/mlflow.db .venv/bin/python scripts/ecosystem_store.py /tmp/eco [--all-fail]

Writes the report tests' smoke pipeline (tests/report/conftest.py: every stage's real stage frame,
result formats and MLflow runs, the engines real ONNX Runtime folders; the raw measurements —
latencies, trial outcomes, camera samples — synthetic and small) under DIR/artifacts, then runs the
report stage on it with the default profile, which attaches each engine's fidelity, latency and
success to its MLflow model and registers the recommended one. Prints the experiment id and the
int8 engine's model id (the MLflow model page to capture). ``--all-fail`` makes every trial a failure,
as the default profile's training budget gives (the report's red banner).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main(out: str, all_fail: bool = False) -> int:
    from mlflow.tracking import MlflowClient
    from tests.report.conftest import (
        EXPERIMENT,
        trial_outcomes,
        write_eval,
        write_select,
        write_smoke_pipeline,
    )

    from edgeflow.core.config import load_stage_config
    from edgeflow.report.config import ReportStageConfig
    from edgeflow.report.stage import report_stage

    root = write_smoke_pipeline(Path(out).resolve() / "artifacts")
    if all_fail:
        write_select(root, {"act": 0, "diffusion": 0})
        write_eval(root, {c: [False] * len(v) for c, v in trial_outcomes().items()})
    os.chdir(REPO)  # as under DVC: the report links the committed results from the repository root
    cfg = load_stage_config(
        ReportStageConfig,
        {
            "base": {"profile": "default", "experiment": EXPERIMENT},
            "paths": {"artifacts": str(root)},
            "report": {},
        },
    )
    report_stage(cfg)
    run_id = json.loads((root / "build-engine" / "int8" / "mlflow_run.json").read_text())["run_id"]
    run = MlflowClient().get_run(run_id)
    print(f"experiment {run.info.experiment_id} model {run.data.tags['edgeflow.model_id']}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], "--all-fail" in sys.argv[2:]))
