"""DVC stage ``train@<policy>``: train LeRobot's ACT or Diffusion Policy on the train split.

Reads ``base``, ``paths``, ``train`` and ``policy.<policy>``; writes ``artifacts/train/<policy>/``
(pretrained_model/, loss.csv, train.json). Resumable checkpoints: ``train.checkpoints_dir``.

    python -m edgeflow.training.stages.train {act,diffusion} [--params params.yaml]

The stage's config is ``Config``; ``run(cfg, args)`` is its body (it calls ``edgeflow.stage.run_stage``).
"""

from __future__ import annotations

from edgeflow.stage import stage_main
from edgeflow.training.config import TrainStageConfig as Config
from edgeflow.training.train import train_stage as run

STAGE = "train"
__all__ = ["STAGE", "Config", "main", "run"]


def main() -> None:
    stage_main(STAGE, Config, run, item_arg="policy")


if __name__ == "__main__":
    main()
