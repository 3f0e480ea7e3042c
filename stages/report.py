"""DVC stage `report`: the seed's tables and plots from the pipeline's metrics (see edgeflow.report.stage)."""

import sys  # noqa: I001
from pathlib import Path

# `python stages/<stage>.py` puts stages/ first on sys.path, where stages/select.py would shadow the
# stdlib's select for every stage: drop it before anything else is imported.
if sys.path and Path(sys.path[0] or ".").resolve() == Path(__file__).resolve().parent:
    del sys.path[0]

from edgeflow.core.stage import stage_main
from edgeflow.report.config import ReportStageConfig
from edgeflow.report.stage import report_stage

if __name__ == "__main__":
    stage_main("report", ReportStageConfig, report_stage)
