"""DVC stage ``eval``: closed-loop trials of every condition, interleaved and paired (edgeflow.control.trials)."""

import sys  # noqa: I001
from pathlib import Path

# `python stages/<stage>.py` puts stages/ first on sys.path, where stages/select.py would shadow the
# stdlib's select for every stage: drop it before anything else is imported.
if sys.path and Path(sys.path[0] or ".").resolve() == Path(__file__).resolve().parent:
    del sys.path[0]

from edgeflow.control.trials import EvalStageConfig, eval_stage
from edgeflow.core.stage import stage_main

if __name__ == "__main__":
    stage_main("eval", EvalStageConfig, eval_stage)
