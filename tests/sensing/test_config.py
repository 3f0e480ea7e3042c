"""conf/camera/*.yaml is where the pipeline's camera settings live; CameraConfig's typed defaults must
be the same values, so a camera built outside the pipeline behaves like the pipeline's."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml

from edgeflow.core.config import from_dict
from edgeflow.params.compose import compose_params
from edgeflow.sensing.config import CameraConfig

REPO = Path(__file__).resolve().parents[2]
OPTIONS = sorted(p.stem for p in (REPO / "conf" / "camera").glob("*.yaml"))


@pytest.mark.parametrize("option", OPTIONS)
def test_each_camera_option_is_the_dataclass_defaults_with_its_backend(option):
    section = yaml.safe_load(compose_params([f"camera={option}"], conf_dir=REPO / "conf"))["camera"]
    assert list(section) == [f.name for f in dataclasses.fields(CameraConfig)], (
        "conf/camera and CameraConfig list different fields (or in another order)"
    )
    assert section["backend"] == option
    assert from_dict(CameraConfig, section, "camera") == CameraConfig(backend=option), (
        f"conf/camera/{option}.yaml and edgeflow.sensing.config.CameraConfig's defaults differ"
    )


INJECTED = [
    "/dev/video0 ! multifilesink location=/tmp/frames-%05d.jpg",
    "/dev/video0 do-timestamp=false",
    '/dev/video0"',
    "/dev/../etc/passwd",
]
INJECTED_URLS = [
    "http://127.0.0.1:8080/cam0 ! multifilesink location=/tmp/x",
    "http://h/a'b",
    "http://h/x,y",
]


def test_camera_devices_that_would_add_pipeline_elements_are_refused():
    """A device string is pasted into GStreamer's pipeline text: camera.device and
    camera_bench.devices accept only a /dev path or an http(s) URL, nothing that adds an element."""
    from edgeflow.core.errors import ConfigError
    from edgeflow.sensing.bench import CameraBenchConfig
    from edgeflow.sensing.camera import CameraError
    from edgeflow.sensing.gstreamer import pipeline_description

    for device in INJECTED:
        with pytest.raises(ConfigError, match="must be a /dev/video\\* path"):
            from_dict(CameraConfig, {"source": "v4l2", "device": device}, prefix="camera")
        with pytest.raises(ConfigError, match="is neither a /dev/video\\* path nor an http:// URL"):
            from_dict(CameraBenchConfig, {"cameras": 1, "devices": [device]}, prefix="camera_bench")
        with pytest.raises(CameraError, match="must be a /dev/video\\* path"):
            pipeline_description(CameraConfig(source="v4l2"), device)
    for url in INJECTED_URLS:
        with pytest.raises(ConfigError, match="must be an http:// URL without spaces"):
            from_dict(CameraConfig, {"source": "http_mjpeg", "device": url}, prefix="camera")
        with pytest.raises(CameraError, match="must be an http:// URL without spaces"):
            pipeline_description(CameraConfig(source="http_mjpeg"), url)
    # what the cameras and the bench's own paced sources really use still builds
    assert "v4l2src device=/dev/video0 " in pipeline_description(CameraConfig(source="v4l2"), "/dev/video0")
    assert "/dev/v4l/by-id/usb-Cam_0-video-index0" in pipeline_description(
        CameraConfig(source="jetson_mjpeg"), "/dev/v4l/by-id/usb-Cam_0-video-index0"
    )
    desc = pipeline_description(CameraConfig(source="http_mjpeg"), "http://127.0.0.1:40123/cam0?fps=30&q=80")
    assert "location=http://127.0.0.1:40123/cam0?fps=30&q=80 " in desc
