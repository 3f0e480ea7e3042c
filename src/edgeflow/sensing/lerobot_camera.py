"""edgeflow's cameras as LeRobot cameras: ``--robot.cameras='{top: {type: edgeflow_gstreamer, ...}}'``.

Importing this module registers two ``lerobot.cameras.CameraConfig`` choices, ``edgeflow_gstreamer``
and ``edgeflow_legacy``. LeRobot's ``make_cameras_from_configs`` then builds them through
``make_device_from_device_class`` (config class ``EdgeflowGStreamerCameraConfig`` → device class
``EdgeflowGStreamerCamera``, looked up on ``edgeflow.sensing``). It imports LeRobot, so it is host
side (or a device with LeRobot installed); the rest of edgeflow.sensing never imports it.

    import edgeflow.sensing.lerobot_camera  # noqa: F401  (registers the choices)
    from lerobot.cameras import make_cameras_from_configs
    from edgeflow.sensing.lerobot_camera import EdgeflowGStreamerCameraConfig
    cams = make_cameras_from_configs({"top": EdgeflowGStreamerCameraConfig(device="/dev/video0", source="v4l2",
                                                                           fps=10, width=640, height=480)})
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from edgeflow.core.optional import require

require("lerobot", "plugging edgeflow cameras into LeRobot")

from lerobot.cameras.camera import Camera  # noqa: E402
from lerobot.cameras.configs import CameraConfig as LeRobotCameraConfig  # noqa: E402

from edgeflow.sensing.camera import ThreadedCamera  # noqa: E402
from edgeflow.sensing.config import CameraConfig  # noqa: E402
from edgeflow.sensing.registry import make_camera  # noqa: E402


@dataclass(kw_only=True)
class _EdgeflowCameraConfigBase(LeRobotCameraConfig):
    # Defaults are edgeflow's CameraConfig's, except the source: a LeRobot robot's camera is a USB one.
    # Device path (/dev/video0) or URL (source=http_mjpeg).
    device: str = CameraConfig.device
    # Where frames come from: http_mjpeg, v4l2, jetson_nvmm, jetson_mjpeg, test (gstreamer only).
    source: str = "v4l2"
    # What a USB camera sends: mjpeg or yuyv.
    pixel_format: str = CameraConfig.pixel_format
    # Channel order handed out.
    color_mode: str = CameraConfig.color_mode
    # A frame older than this at hand-off is flagged stale (ms).
    stale_after_ms: float = CameraConfig.stale_after_ms
    # The reader reports a stall after this long without a frame (ms).
    stall_timeout_ms: float = CameraConfig.stall_timeout_ms
    # Opening the source and its first frame may take this long (ms).
    connect_timeout_ms: float = CameraConfig.connect_timeout_ms
    # Reconnect attempts after a disconnect, and the pause between them (ms).
    reconnect_attempts: int = CameraConfig.reconnect_attempts
    reconnect_interval_ms: float = CameraConfig.reconnect_interval_ms

    backend = ""

    def to_edgeflow(self) -> CameraConfig:
        """The equivalent edgeflow CameraConfig (validated there: bad values fail in one line)."""
        return CameraConfig(
            backend=self.backend,
            source=self.source,
            device=self.device,
            fps=self.fps or 30,
            width_px=self.width or 640,
            height_px=self.height or 480,
            pixel_format=self.pixel_format,
            color_mode=self.color_mode,
            stale_after_ms=self.stale_after_ms,
            stall_timeout_ms=self.stall_timeout_ms,
            connect_timeout_ms=self.connect_timeout_ms,
            reconnect_attempts=self.reconnect_attempts,
            reconnect_interval_ms=self.reconnect_interval_ms,
        )


@LeRobotCameraConfig.register_subclass("edgeflow_gstreamer")
@dataclass(kw_only=True)
class EdgeflowGStreamerCameraConfig(_EdgeflowCameraConfigBase):
    """A GStreamer appsink camera (edgeflow.sensing.gstreamer) for LeRobot."""

    backend = "gstreamer"


@LeRobotCameraConfig.register_subclass("edgeflow_legacy")
@dataclass(kw_only=True)
class EdgeflowLegacyCameraConfig(_EdgeflowCameraConfigBase):
    """An OpenCV camera (edgeflow.sensing.legacy) for LeRobot."""

    backend = "legacy"


class _EdgeflowLeRobotCamera(Camera):
    """LeRobot's Camera ABC over an edgeflow ThreadedCamera (same semantics, LeRobot's type)."""

    def __init__(self, config: _EdgeflowCameraConfigBase) -> None:
        super().__init__(config)
        self.config = config
        self.impl: ThreadedCamera = make_camera(config.to_edgeflow(), name=config.device or config.source)
        self.fps, self.width, self.height = self.impl.fps, self.impl.width, self.impl.height

    def __str__(self) -> str:
        return f"{type(self).__name__}({self.impl.name})"

    @property
    def is_connected(self) -> bool:
        return self.impl.is_connected

    @staticmethod
    def find_cameras() -> list[dict[str, Any]]:
        return ThreadedCamera.find_cameras()

    def connect(self, warmup: bool = True) -> None:
        self.impl.connect(warmup=warmup)

    def read(self) -> Any:
        return self.impl.read()

    def async_read(self, timeout_ms: float = 200) -> Any:
        return self.impl.async_read(timeout_ms=timeout_ms)

    def read_latest(self, max_age_ms: int = 500) -> Any:
        return self.impl.read_latest(max_age_ms=max_age_ms)

    def async_read_frame(self, timeout_ms: float = 200) -> Any:
        """edgeflow's hand-off with capture timestamp and stale flag (see ThreadedCamera)."""
        return self.impl.async_read_frame(timeout_ms=timeout_ms)

    def disconnect(self) -> None:
        self.impl.disconnect()


class EdgeflowGStreamerCamera(_EdgeflowLeRobotCamera):
    """LeRobot camera for ``type: edgeflow_gstreamer``."""


class EdgeflowLegacyCamera(_EdgeflowLeRobotCamera):
    """LeRobot camera for ``type: edgeflow_legacy``."""
