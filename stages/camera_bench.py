"""DVC stage camera-bench@<backend>: legacy (OpenCV) against GStreamer appsink capture, the seed's
three cameras at 640x480 and 10 fps. Usage: python stages/camera_bench.py {legacy,gstreamer}"""

import sys  # noqa: I001
from pathlib import Path

# `python stages/<stage>.py` puts stages/ first on sys.path, where stages/select.py would shadow the
# stdlib's select for every stage: drop it before anything else is imported.
if sys.path and Path(sys.path[0] or ".").resolve() == Path(__file__).resolve().parent:
    del sys.path[0]

from edgeflow.core.stage import stage_main
from edgeflow.sensing.bench import CameraBenchStageConfig, camera_bench_stage

if __name__ == "__main__":
    stage_main("camera-bench", CameraBenchStageConfig, camera_bench_stage, item_arg="backend")
