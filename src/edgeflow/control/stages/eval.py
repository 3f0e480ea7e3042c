"""DVC stage ``eval`` (device-bound): closed-loop trials of every condition, interleaved in seeded blocks and
paired on initial states (the schedule and trials: ``edgeflow.control.trials``).

    python -m edgeflow.control.stages.eval [--params params.yaml]

The stage's config is ``Config``; ``run(cfg, args)`` is its body (it calls ``edgeflow.stage.run_stage``).
"""

from __future__ import annotations

from edgeflow.control.trials import EvalStageConfig as Config
from edgeflow.control.trials import eval_stage as run
from edgeflow.stage import stage_main

STAGE = "eval"
__all__ = ["STAGE", "Config", "main", "run"]


def main() -> None:
    stage_main(STAGE, Config, run)


if __name__ == "__main__":
    main()
