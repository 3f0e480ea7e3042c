"""DVC stage feasibility: control-loop verdicts per (precision, n_action_steps) from every engine's
measured latencies, and the deployed point's (artifacts/feasibility/)."""

from edgeflow.bench.config import FeasibilityStageConfig
from edgeflow.bench.stages import feasibility_stage
from edgeflow.core.stage import stage_main

if __name__ == "__main__":
    stage_main("feasibility", FeasibilityStageConfig, feasibility_stage, device_bound=False)
