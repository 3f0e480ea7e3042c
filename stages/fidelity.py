"""DVC stage fidelity@<precision> (device-bound): the engine against the saved FP32 reference, per action
dimension as % of the dataset range (artifacts/fidelity/<precision>/).

    python stages/fidelity.py int8
"""

from edgeflow.bench.config import FidelityStageConfig
from edgeflow.bench.stages import fidelity_stage
from edgeflow.core.stage import stage_main

if __name__ == "__main__":
    stage_main("fidelity", FidelityStageConfig, fidelity_stage, item_arg="precision")
