"""Camera capture behind LeRobot's camera API (``legacy`` OpenCV and ``gstreamer`` appsink backends),
a live paced MJPEG source for benchmarking without cameras, resource sampling (psutil, tegrastats)
and the ``camera-bench`` stage. Device side: numpy, OpenCV and PyGObject only, Python 3.10.

``edgeflow.sensing.lerobot_camera`` (host side: it imports LeRobot) registers these cameras as
LeRobot camera types ``edgeflow_gstreamer`` / ``edgeflow_legacy``."""

from typing import Any

from edgeflow.sensing.camera import CameraError, CameraStatus, Frame, ThreadedCamera
from edgeflow.sensing.config import CameraConfig
from edgeflow.sensing.registry import CAMERAS, make_camera

__all__ = ["CAMERAS", "CameraConfig", "CameraError", "CameraStatus", "Frame", "ThreadedCamera", "make_camera"]

# LeRobot's make_device_from_device_class looks the device class up on this package.
_LEROBOT_CLASSES = ("EdgeflowGStreamerCamera", "EdgeflowLegacyCamera")


def __getattr__(name: str) -> Any:
    if name in _LEROBOT_CLASSES:
        from edgeflow.sensing import lerobot_camera

        return getattr(lerobot_camera, name)
    raise AttributeError(f"module 'edgeflow.sensing' has no attribute {name!r}")
