"""DVC stage ``dataset``: validate artifacts/collect/dataset, split it by episode, per-dimension stats and card
→ artifacts/dataset.

    python -m edgeflow.data.stages.dataset [--params params.yaml]

The stage's config is ``Config``; ``run(cfg, args)`` is its body (it calls ``edgeflow.stage.run_stage``).
"""

from __future__ import annotations

from edgeflow.data.config import DatasetStageConfig as Config
from edgeflow.data.dataset import dataset_stage as run
from edgeflow.stage import stage_main

STAGE = "dataset"
__all__ = ["STAGE", "Config", "main", "run"]


def main() -> None:
    stage_main(STAGE, Config, run)


if __name__ == "__main__":
    main()
