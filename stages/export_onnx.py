"""DVC stage export-onnx: the selected policy's inference graph → artifacts/export-onnx/ (+ parity)."""

from edgeflow.core.stage import stage_main
from edgeflow.export.stage import ExportOnnxStageConfig, export_onnx_stage

if __name__ == "__main__":
    stage_main("export-onnx", ExportOnnxStageConfig, export_onnx_stage)
