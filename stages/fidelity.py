"""DVC stage fidelity@<precision> (device-bound): the engine against the saved FP32 reference, per action
dimension as % of the dataset range (artifacts/fidelity/<precision>/).

    python stages/fidelity.py int8
"""

import sys  # noqa: I001
from pathlib import Path

# `python stages/<stage>.py` puts stages/ first on sys.path, where stages/select.py would shadow the
# stdlib's select for every stage: drop it before anything else is imported.
if sys.path and Path(sys.path[0] or ".").resolve() == Path(__file__).resolve().parent:
    del sys.path[0]

from edgeflow.bench.config import FidelityStageConfig
from edgeflow.bench.stages import fidelity_stage
from edgeflow.core.stage import stage_main

if __name__ == "__main__":
    stage_main("fidelity", FidelityStageConfig, fidelity_stage, item_arg="precision")
