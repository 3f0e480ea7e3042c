"""DVC stage ``train@<policy>``: train LeRobot's ACT or Diffusion Policy on the train split.

    python stages/train.py {act,diffusion} [--params params.yaml]

Reads ``base``, ``paths``, ``train`` and ``policy.<policy>``; writes ``artifacts/train/<policy>/``
(pretrained_model/, loss.csv, train.json). Resumable checkpoints: ``train.checkpoints_dir``.
"""

from edgeflow.core.stage import stage_main
from edgeflow.training.config import TrainStageConfig
from edgeflow.training.stage import train_stage

if __name__ == "__main__":
    stage_main("train", TrainStageConfig, train_stage, item_arg="policy")
