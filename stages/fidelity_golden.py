"""DVC stage fidelity-golden (host): FP32 PyTorch reference outputs on real held-out frames, saved for
the device-side fidelity and benchmark stages (artifacts/fidelity-golden/{golden.npz, golden.json})."""

from edgeflow.bench.config import FidelityGoldenStageConfig
from edgeflow.bench.golden import golden_stage
from edgeflow.core.stage import stage_main

if __name__ == "__main__":
    stage_main("fidelity-golden", FidelityGoldenStageConfig, golden_stage)
