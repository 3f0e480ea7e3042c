"""DVC stage ``collect``: demonstrations (scripted expert in the sim, or SO-101 teleop) → artifacts/collect/dataset
(a LeRobotDataset).

    python -m edgeflow.data.stages.collect [--params params.yaml]

The stage's config is ``Config``; ``run(cfg, args)`` is its body (it calls ``edgeflow.stage.run_stage``).
"""

from __future__ import annotations

from edgeflow.data.collect import collect_stage as run
from edgeflow.data.config import CollectStageConfig as Config
from edgeflow.stage import stage_main

STAGE = "collect"
__all__ = ["STAGE", "Config", "main", "run"]


def main() -> None:
    stage_main(STAGE, Config, run)


if __name__ == "__main__":
    main()
