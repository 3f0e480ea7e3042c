"""DVC stage ``select``: evaluate each trained policy in closed loop, apply the criterion, name one.

Writes ``artifacts/select/selected.json`` (the choice and every candidate's reasons), per-policy
``eval_<policy>.json`` and episode videos.

    python -m edgeflow.training.stages.select [--params params.yaml]

The stage's config is ``Config``; ``run(cfg, args)`` is its body (it calls ``edgeflow.stage.run_stage``).
"""

from __future__ import annotations

from edgeflow.stage import stage_main
from edgeflow.training.select import SelectStageConfig as Config
from edgeflow.training.select import select_stage as run

STAGE = "select"
__all__ = ["STAGE", "Config", "main", "run"]


def main() -> None:
    stage_main(STAGE, Config, run)


if __name__ == "__main__":
    main()
