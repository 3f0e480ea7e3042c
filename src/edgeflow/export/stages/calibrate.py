"""DVC stage ``calibrate``: ~100 stratified training observations, preprocessed as the engine does, and the INT8
ranges (artifacts/calibrate/).

    python -m edgeflow.export.stages.calibrate [--params params.yaml]

The stage's config is ``Config``; ``run(cfg, args)`` is its body (it calls ``edgeflow.stage.run_stage``).
"""

from __future__ import annotations

from edgeflow.export.calibrate import CalibrateStageConfig as Config
from edgeflow.export.calibrate import calibrate_stage as run
from edgeflow.stage import stage_main

STAGE = "calibrate"
__all__ = ["STAGE", "Config", "main", "run"]


def main() -> None:
    stage_main(STAGE, Config, run)


if __name__ == "__main__":
    main()
