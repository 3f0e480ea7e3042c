"""DVC stage ``dataset``: validate artifacts/collect/dataset, split it, stats and card → artifacts/dataset.

    python stages/dataset.py [--params params.yaml]
"""

from edgeflow.core.stage import stage_main
from edgeflow.data.config import DatasetStageConfig
from edgeflow.data.dataset import dataset_stage

if __name__ == "__main__":
    stage_main("dataset", DatasetStageConfig, dataset_stage)
