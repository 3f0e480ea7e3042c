"""DVC stage ``fidelity-golden`` (host): FP32 PyTorch reference outputs on real held-out frames, saved for the
device-side fidelity and benchmark stages (artifacts/fidelity-golden/{golden.npz, golden.json}).

    python -m edgeflow.measure.stages.fidelity_golden [--params params.yaml]

The stage's config is ``Config``; ``run(cfg, args)`` is its body (it calls ``edgeflow.stage.run_stage``).
"""

from __future__ import annotations

from edgeflow.measure.config import FidelityGoldenStageConfig as Config
from edgeflow.measure.golden import golden_stage as run
from edgeflow.stage import stage_main

STAGE = "fidelity-golden"
__all__ = ["STAGE", "Config", "main", "run"]


def main() -> None:
    stage_main(STAGE, Config, run)


if __name__ == "__main__":
    main()
