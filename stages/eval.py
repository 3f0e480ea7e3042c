"""DVC stage ``eval``: closed-loop trials of every condition, interleaved and paired (edgeflow.control.trials)."""

from edgeflow.control.trials import EvalStageConfig, eval_stage
from edgeflow.core.stage import stage_main

if __name__ == "__main__":
    stage_main("eval", EvalStageConfig, eval_stage)
