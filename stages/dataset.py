"""DVC stage ``dataset``: validate artifacts/collect/dataset, split it, stats and card → artifacts/dataset.

python stages/dataset.py [--params params.yaml]
"""

import sys  # noqa: I001
from pathlib import Path

# `python stages/<stage>.py` puts stages/ first on sys.path, where stages/select.py would shadow the
# stdlib's select for every stage: drop it before anything else is imported.
if sys.path and Path(sys.path[0] or ".").resolve() == Path(__file__).resolve().parent:
    del sys.path[0]

from edgeflow.core.stage import stage_main
from edgeflow.data.config import DatasetStageConfig
from edgeflow.data.dataset import dataset_stage

if __name__ == "__main__":
    stage_main("dataset", DatasetStageConfig, dataset_stage)
