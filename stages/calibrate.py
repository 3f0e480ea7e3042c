"""DVC stage calibrate: ~100 stratified training observations, preprocessed, and INT8 ranges."""

import sys  # noqa: I001
from pathlib import Path

# `python stages/<stage>.py` puts stages/ first on sys.path, where stages/select.py would shadow the
# stdlib's select for every stage: drop it before anything else is imported.
if sys.path and Path(sys.path[0] or ".").resolve() == Path(__file__).resolve().parent:
    del sys.path[0]

from edgeflow.core.stage import stage_main
from edgeflow.export.calibrate import CalibrateStageConfig
from edgeflow.export.stage import calibrate_stage

if __name__ == "__main__":
    stage_main("calibrate", CalibrateStageConfig, calibrate_stage)
