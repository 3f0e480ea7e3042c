"""DVC stage calibrate: ~100 stratified training observations, preprocessed, and INT8 ranges."""

from edgeflow.core.stage import stage_main
from edgeflow.export.calibrate import CalibrateStageConfig
from edgeflow.export.stage import calibrate_stage

if __name__ == "__main__":
    stage_main("calibrate", CalibrateStageConfig, calibrate_stage)
