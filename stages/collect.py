"""DVC stage ``collect``: demonstrations → artifacts/collect/dataset (a LeRobotDataset).

python stages/collect.py [--params params.yaml]
"""

import sys  # noqa: I001
from pathlib import Path

# `python stages/<stage>.py` puts stages/ first on sys.path, where stages/select.py would shadow the
# stdlib's select for every stage: drop it before anything else is imported.
if sys.path and Path(sys.path[0] or ".").resolve() == Path(__file__).resolve().parent:
    del sys.path[0]

from edgeflow.core.stage import stage_main
from edgeflow.data.collect import collect_stage
from edgeflow.data.config import CollectStageConfig

if __name__ == "__main__":
    stage_main("collect", CollectStageConfig, collect_stage)
