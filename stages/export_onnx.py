"""DVC stage export-onnx: the selected policy's inference graph → artifacts/export-onnx/ (+ parity)."""

import sys  # noqa: I001
from pathlib import Path

# `python stages/<stage>.py` puts stages/ first on sys.path, where stages/select.py would shadow the
# stdlib's select for every stage: drop it before anything else is imported.
if sys.path and Path(sys.path[0] or ".").resolve() == Path(__file__).resolve().parent:
    del sys.path[0]

from edgeflow.core.stage import stage_main
from edgeflow.export.stage import ExportOnnxStageConfig, export_onnx_stage

if __name__ == "__main__":
    stage_main("export-onnx", ExportOnnxStageConfig, export_onnx_stage)
