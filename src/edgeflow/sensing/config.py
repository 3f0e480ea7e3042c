"""Camera configuration (the ``camera`` section of params.yaml, one per conf/camera option).

Field names follow edgeflow's units-in-names rule; the camera objects expose LeRobot's ``fps``,
``width`` and ``height`` attributes, so they drop into code written against LeRobot's ``Camera``.

The pipeline's values are ``conf/camera/gstreamer.yaml``'s (``legacy.yaml`` inherits them); the
defaults below are the same values, typed, for code that builds a camera outside the pipeline, and
tests/sensing/test_config.py fails when the two differ.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from edgeflow.core.config import require_positive, validate_choice

ColorMode = Literal["rgb", "bgr"]
# Where frames come from. http_mjpeg: an MJPEG-over-HTTP URL (the bench's paced source, IP cameras);
# v4l2: a USB camera (/dev/videoN) on any Linux; jetson_nvmm: a V4L2 camera through nvv4l2camerasrc into
# NVMM memory; jetson_mjpeg: a USB MJPEG camera decoded by the Jetson's hardware JPEG decoder;
# test: GStreamer's videotestsrc (live, no decode).
SOURCES = ("http_mjpeg", "v4l2", "jetson_nvmm", "jetson_mjpeg", "test")
PIXEL_FORMATS = ("mjpeg", "yuyv")


@dataclass(frozen=True)
class CameraConfig:
    # Capture backend, by registry name: legacy (OpenCV VideoCapture) or gstreamer (appsink pipeline).
    backend: str = "gstreamer"
    # Where frames come from (see SOURCES): http_mjpeg, v4l2, jetson_nvmm, jetson_mjpeg, test.
    source: str = "http_mjpeg"
    # Device path (/dev/video0) or URL (http_mjpeg); empty where the caller supplies it (the bench).
    device: str = ""
    # Frame rate the camera is asked for (frames per second).
    fps: int = 10
    # Frame size handed to the caller, in pixels.
    width_px: int = 640
    height_px: int = 480
    # What the camera sends over USB: mjpeg (decoded on the host) or yuyv (raw). v4l2/jetson only.
    pixel_format: str = "mjpeg"
    # Channel order of the frames handed out (LeRobot's default: rgb).
    color_mode: ColorMode = "rgb"
    # A frame older than this at hand-off is flagged stale (ms).
    stale_after_ms: float = 250.0
    # The reader thread reports a stall when no frame arrived for this long (ms).
    stall_timeout_ms: float = 1000.0
    # Opening the source and receiving its first frame may take this long (ms).
    connect_timeout_ms: float = 5000.0
    # Reconnect attempts after a disconnect before the camera reports failed (0: none).
    reconnect_attempts: int = 3
    # Pause between reconnect attempts (ms).
    reconnect_interval_ms: float = 500.0
    # A stall longer than this is handled as a disconnect, i.e. reconnected (ms; 0: keep waiting).
    reconnect_after_stall_ms: float = 3000.0
    # appsink queue depth (gstreamer): the newest N decoded frames are kept, older ones dropped.
    max_buffers: int = 2

    def __post_init__(self) -> None:
        from edgeflow.sensing.registry import CAMERAS

        validate_choice("backend", self.backend, CAMERAS.names())
        validate_choice("source", self.source, SOURCES)
        validate_choice("pixel_format", self.pixel_format, PIXEL_FORMATS)
        validate_choice("color_mode", self.color_mode, ("rgb", "bgr"))
        require_positive(
            fps=self.fps,
            width_px=self.width_px,
            height_px=self.height_px,
            stale_after_ms=self.stale_after_ms,
            stall_timeout_ms=self.stall_timeout_ms,
            connect_timeout_ms=self.connect_timeout_ms,
            max_buffers=self.max_buffers,
        )
        if self.width_px % 2 or self.height_px % 2:
            raise ValueError(
                f"width_px x height_px must be even (camera formats are 4:2:x), got {self.width_px}x{self.height_px}"
            )
        if self.width_px > 7680 or self.height_px > 4320:
            raise ValueError(
                f"width_px x height_px {self.width_px}x{self.height_px} is larger than 8K (7680x4320)"
            )
        if self.reconnect_attempts < 0 or self.reconnect_interval_ms < 0 or self.reconnect_after_stall_ms < 0:
            raise ValueError(
                "reconnect_attempts, reconnect_interval_ms and reconnect_after_stall_ms must be >= 0"
            )
        if self.device and self.source != "test":
            check_device_string(self.device, self.source, "device")

    @property
    def period_s(self) -> float:
        """Nominal frame period (s)."""
        return 1.0 / self.fps


# A V4L2 device path, and an http(s) URL, as the GStreamer pipeline text takes them unquoted: no
# spaces, '!', quotes, commas or parentheses, which would end the property and start another
# element (``/dev/video0 ! multifilesink location=…``).
_DEVICE_PATH = re.compile(r"/dev/[A-Za-z0-9_][A-Za-z0-9_./-]*")
_URL = re.compile(r"https?://[A-Za-z0-9._~:/?#\[\]@%&=+;-]+")
PATH_SOURCES = ("v4l2", "jetson_nvmm", "jetson_mjpeg")


def check_device_string(device: str, source: str | None, key: str) -> str:
    """``device`` checked for ``source`` (None: either kind): a ``/dev/…`` path for the V4L2 sources,
    an ``http(s)://`` URL for ``http_mjpeg``, nothing a pipeline description would read as more
    elements or properties. Raises ``ValueError`` naming ``key``; returns ``device``."""
    if not isinstance(device, str):
        raise ValueError(f"{key} must be a device path or URL, got {device!r}")
    path_ok = bool(_DEVICE_PATH.fullmatch(device)) and "/../" not in f"{device}/"
    url_ok = bool(_URL.fullmatch(device))
    if source in PATH_SOURCES and not path_ok:
        raise ValueError(
            f"{key} for source={source} must be a /dev/video* path (letters, digits, '_./-'), got {device!r}"
        )
    if source == "http_mjpeg" and not url_ok:
        raise ValueError(
            f"{key} for source=http_mjpeg must be an http:// URL without spaces, quotes, '!', ',' or "
            f"parentheses, got {device!r}"
        )
    if source is None and not (path_ok or url_ok):
        raise ValueError(f"{key} entry {device!r} is neither a /dev/video* path nor an http:// URL")
    return device
