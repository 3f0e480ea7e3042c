"""DVC stage ``train@<policy>``: train LeRobot's ACT or Diffusion Policy on the train split.

    python stages/train.py {act,diffusion} [--params params.yaml]

Reads ``base``, ``paths``, ``train`` and ``policy.<policy>``; writes ``artifacts/train/<policy>/``
(pretrained_model/, loss.csv, train.json). Resumable checkpoints: ``train.checkpoints_dir``.
"""

import sys  # noqa: I001
from pathlib import Path

# `python stages/<stage>.py` puts stages/ first on sys.path, where stages/select.py would shadow the
# stdlib's select for every stage: drop it before anything else is imported.
if sys.path and Path(sys.path[0] or ".").resolve() == Path(__file__).resolve().parent:
    del sys.path[0]

from edgeflow.core.stage import stage_main
from edgeflow.training.config import TrainStageConfig
from edgeflow.training.stage import train_stage

if __name__ == "__main__":
    stage_main("train", TrainStageConfig, train_stage, item_arg="policy")
