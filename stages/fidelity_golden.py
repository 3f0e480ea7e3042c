"""DVC stage fidelity-golden (host): FP32 PyTorch reference outputs on real held-out frames, saved for
the device-side fidelity and benchmark stages (artifacts/fidelity-golden/{golden.npz, golden.json})."""

import sys  # noqa: I001
from pathlib import Path

# `python stages/<stage>.py` puts stages/ first on sys.path, where stages/select.py would shadow the
# stdlib's select for every stage: drop it before anything else is imported.
if sys.path and Path(sys.path[0] or ".").resolve() == Path(__file__).resolve().parent:
    del sys.path[0]

from edgeflow.bench.config import FidelityGoldenStageConfig
from edgeflow.bench.golden import golden_stage
from edgeflow.core.stage import stage_main

if __name__ == "__main__":
    stage_main("fidelity-golden", FidelityGoldenStageConfig, golden_stage)
