"""DVC stage ``select``: evaluate each trained policy in closed loop, apply the criterion, name one.

    python stages/select.py [--params params.yaml]

Writes ``artifacts/select/selected.json`` (the choice and every candidate's reasons), per-policy
``eval_<policy>.json`` and episode videos.
"""

from edgeflow.core.stage import stage_main
from edgeflow.training.select import SelectStageConfig, select_stage

if __name__ == "__main__":
    stage_main("select", SelectStageConfig, select_stage)
