"""DVC stage `report`: the seed's tables and plots from the pipeline's metrics (see edgeflow.report.stage)."""

from edgeflow.core.stage import stage_main
from edgeflow.report.config import ReportStageConfig
from edgeflow.report.stage import report_stage

if __name__ == "__main__":
    stage_main("report", ReportStageConfig, report_stage)
