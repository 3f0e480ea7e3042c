"""DVC stage camera-bench@<backend>: legacy (OpenCV) against GStreamer appsink capture, the seed's
three cameras at 640x480 and 10 fps. Usage: python stages/camera_bench.py {legacy,gstreamer}"""

from edgeflow.core.stage import stage_main
from edgeflow.sensing.bench import CameraBenchStageConfig, camera_bench_stage

if __name__ == "__main__":
    stage_main("camera-bench", CameraBenchStageConfig, camera_bench_stage, item_arg="backend")
