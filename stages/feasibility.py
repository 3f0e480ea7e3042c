"""DVC stage feasibility: control-loop verdicts per (precision, n_action_steps) from every engine's
measured latencies, and the deployed point's (artifacts/feasibility/)."""

import sys  # noqa: I001
from pathlib import Path

# `python stages/<stage>.py` puts stages/ first on sys.path, where stages/select.py would shadow the
# stdlib's select for every stage: drop it before anything else is imported.
if sys.path and Path(sys.path[0] or ".").resolve() == Path(__file__).resolve().parent:
    del sys.path[0]

from edgeflow.bench.config import FeasibilityStageConfig
from edgeflow.bench.stages import feasibility_stage
from edgeflow.core.stage import stage_main

if __name__ == "__main__":
    stage_main("feasibility", FeasibilityStageConfig, feasibility_stage, device_bound=False)
