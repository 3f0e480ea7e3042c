"""DVC stage benchmark@<precision> (device-bound): the timing protocol on the engine and, in the same run,
the PyTorch eager baseline and the peak matrix-multiply rate (artifacts/benchmark/<precision>/).

    python stages/benchmark.py int8
"""

import sys  # noqa: I001
from pathlib import Path

# `python stages/<stage>.py` puts stages/ first on sys.path, where stages/select.py would shadow the
# stdlib's select for every stage: drop it before anything else is imported.
if sys.path and Path(sys.path[0] or ".").resolve() == Path(__file__).resolve().parent:
    del sys.path[0]

from edgeflow.bench.config import BenchmarkStageConfig
from edgeflow.bench.stages import benchmark_stage
from edgeflow.core.stage import stage_main

if __name__ == "__main__":
    stage_main("benchmark", BenchmarkStageConfig, benchmark_stage, item_arg="precision")
