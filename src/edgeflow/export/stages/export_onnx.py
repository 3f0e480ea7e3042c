"""DVC stage ``export-onnx``: the selected policy's inference graph → artifacts/export-onnx/ (+ parity vs PyTorch).

    python -m edgeflow.export.stages.export_onnx [--params params.yaml]

The stage's config is ``Config``; ``run(cfg, args)`` is its body (it calls ``edgeflow.stage.run_stage``).
"""

from __future__ import annotations

from edgeflow.export.export_onnx import ExportOnnxStageConfig as Config
from edgeflow.export.export_onnx import export_onnx_stage as run
from edgeflow.stage import stage_main

STAGE = "export-onnx"
__all__ = ["STAGE", "Config", "main", "run"]


def main() -> None:
    stage_main(STAGE, Config, run)


if __name__ == "__main__":
    main()
