"""Which typed config each DVC stage reads (``dvc.yaml`` stage name → config class).

Tests use this to check that every stage's ``params:`` in ``dvc.yaml`` lists exactly the sections
its config reads, and that every conf/ group option validates for every stage.
"""

from __future__ import annotations

import importlib

# DVC stage name (without matrix item) → "module:Class" of its stage config.
STAGE_CONFIGS: dict[str, str] = {
    "collect": "edgeflow.data.config:CollectStageConfig",
    "dataset": "edgeflow.data.config:DatasetStageConfig",
    "train": "edgeflow.training.config:TrainStageConfig",
    "select": "edgeflow.training.select:SelectStageConfig",
    "export-onnx": "edgeflow.export.stage:ExportOnnxStageConfig",
    "calibrate": "edgeflow.export.calibrate:CalibrateStageConfig",
    "build-engine": "edgeflow.engines.build:BuildEngineStageConfig",
    "camera-bench": "edgeflow.sensing.bench:CameraBenchStageConfig",
    "fidelity-golden": "edgeflow.bench.config:FidelityGoldenStageConfig",
    "fidelity": "edgeflow.bench.config:FidelityStageConfig",
    "benchmark": "edgeflow.bench.config:BenchmarkStageConfig",
    "feasibility": "edgeflow.bench.config:FeasibilityStageConfig",
    "eval": "edgeflow.control.trials:EvalStageConfig",
    "report": "edgeflow.report.config:ReportStageConfig",
}


# Stages that run on the device (DESIGN.md "Host side and device side"): with a remote `device` their
# stage_main sends inputs, runs there and brings verified outputs back (edgeflow.remote.dispatch).
DEVICE_STAGES: frozenset[str] = frozenset({"build-engine", "fidelity", "benchmark", "eval", "camera-bench"})


def stage_config_class(stage: str) -> type:
    """The config class of DVC stage ``stage`` (``build-engine@int8`` → ``build-engine``)."""
    name = stage.split("@")[0]
    module, cls = STAGE_CONFIGS[name].split(":")
    return getattr(importlib.import_module(module), cls)
