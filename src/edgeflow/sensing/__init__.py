"""Camera capture behind LeRobot's camera API (``legacy`` OpenCV and ``gstreamer`` appsink backends),
a live paced MJPEG source for benchmarking without cameras, resource sampling (psutil, tegrastats)
and the ``camera-bench`` stage. Device side: numpy, OpenCV and PyGObject only, Python 3.10."""

from edgeflow.sensing.camera import CameraError, CameraStatus, Frame, ThreadedCamera
from edgeflow.sensing.config import CameraConfig
from edgeflow.sensing.registry import CAMERAS, make_camera

__all__ = ["CAMERAS", "CameraConfig", "CameraError", "CameraStatus", "Frame", "ThreadedCamera", "make_camera"]
