"""DVC stage ``select``: evaluate each trained policy in closed loop, apply the criterion, name one.

    python stages/select.py [--params params.yaml]

Writes ``artifacts/select/selected.json`` (the choice and every candidate's reasons), per-policy
``eval_<policy>.json`` and episode videos.
"""

import sys  # noqa: I001
from pathlib import Path

# `python stages/<stage>.py` puts stages/ first on sys.path, where stages/select.py would shadow the
# stdlib's select for every stage: drop it before anything else is imported.
if sys.path and Path(sys.path[0] or ".").resolve() == Path(__file__).resolve().parent:
    del sys.path[0]

from edgeflow.core.stage import stage_main
from edgeflow.training.select import SelectStageConfig, select_stage

if __name__ == "__main__":
    stage_main("select", SelectStageConfig, select_stage)
