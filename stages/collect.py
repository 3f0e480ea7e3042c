"""DVC stage ``collect``: demonstrations → artifacts/collect/dataset (a LeRobotDataset).

    python stages/collect.py [--params params.yaml]
"""

from edgeflow.core.stage import stage_main
from edgeflow.data.collect import collect_stage
from edgeflow.data.config import CollectStageConfig

if __name__ == "__main__":
    stage_main("collect", CollectStageConfig, collect_stage)
