"""DVC stage build-engine@<precision>: one engine folder (model + engine.json + layers.json)."""

from edgeflow.core.stage import stage_main
from edgeflow.engines.build import BuildEngineStageConfig, build_engine_stage

if __name__ == "__main__":
    stage_main("build-engine", BuildEngineStageConfig, build_engine_stage, item_arg="precision")
