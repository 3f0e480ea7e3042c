"""``legacy``: OpenCV ``VideoCapture`` the way LeRobot's ``OpenCVCamera`` uses it — decode into host
memory (BGR), colour conversion (``cvtColor``), a fresh array per frame — in a background thread.

Sources: ``v4l2`` (``/dev/videoN`` through OpenCV's V4L2 backend, FOURCC, size and rate set and
checked as LeRobot does) and ``http_mjpeg`` (a URL through OpenCV's FFmpeg backend, with open and
read timeouts so a dead or silent stream can never block the reader for longer than
``stall_timeout_ms``). OpenCV's own threads are pinned to 1, as in LeRobot.
"""

from __future__ import annotations

import logging
import time

from edgeflow.core.optional import require
from edgeflow.sensing.camera import CameraError, RawFrame, StreamEnded, ThreadedCamera
from edgeflow.sensing.registry import CAMERAS

log = logging.getLogger(__name__)

_SOURCES = ("v4l2", "http_mjpeg")


@CAMERAS.register("legacy")
class LegacyCamera(ThreadedCamera):
    """OpenCV capture (see the module docstring)."""

    backend = "legacy"

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        if self.config.source not in _SOURCES:
            raise CameraError(
                f"camera backend legacy cannot read source={self.config.source}; valid: {', '.join(_SOURCES)} "
                "(or use backend=gstreamer)"
            )
        if not self.device:
            raise CameraError(f"camera {self.name}: source={self.config.source} needs a device (path or URL)")
        self._cv2 = require("cv2", "the legacy (OpenCV) camera backend")
        self._cap = None

    def _open(self) -> None:
        cv2 = self._cv2
        cfg = self.config
        cv2.setNumThreads(1)
        if cfg.source == "http_mjpeg":
            params = [
                cv2.CAP_PROP_OPEN_TIMEOUT_MSEC,
                int(cfg.connect_timeout_ms),
                cv2.CAP_PROP_READ_TIMEOUT_MSEC,
                int(cfg.stall_timeout_ms),
            ]
            cap = cv2.VideoCapture(self.device, cv2.CAP_FFMPEG, params)
        else:
            cap = cv2.VideoCapture(self.device, cv2.CAP_V4L2)
        if not cap.isOpened():
            cap.release()
            raise CameraError(f"camera {self.name}: OpenCV cannot open {self.device}")
        if cfg.source == "v4l2":
            fourcc = "MJPG" if cfg.pixel_format == "mjpeg" else "YUYV"
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*fourcc))
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, float(cfg.width_px))
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, float(cfg.height_px))
            cap.set(cv2.CAP_PROP_FPS, float(cfg.fps))
            got = (round(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), round(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
            if got != (cfg.width_px, cfg.height_px):
                cap.release()
                raise CameraError(
                    f"camera {self.name}: {self.device} gives {got[0]}x{got[1]}, not {cfg.width_px}x{cfg.height_px}"
                )
        self._cap = cap

    def _grab(self, timeout_s: float) -> RawFrame | None:
        # OpenCV cannot wait with a timeout: the read blocks until a frame or the read timeout.
        cv2 = self._cv2
        cap = self._cap
        if cap is None:
            raise StreamEnded("capture closed")
        t0 = time.monotonic()
        ok, bgr = cap.read()
        if not ok or bgr is None:
            waited_ms = (time.monotonic() - t0) * 1000
            if waited_ms >= 0.9 * self.config.stall_timeout_ms:
                self.stalls += 1
                raise StreamEnded(f"no frame for {waited_ms:.0f} ms (read timeout)")
            raise StreamEnded("read failed (stream closed)")
        h, w = bgr.shape[:2]
        if (w, h) != (self.config.width_px, self.config.height_px):
            # LeRobot's OpenCVCamera refuses a mismatched frame; scaling here would hide a wrong stream.
            raise StreamEnded(f"frame is {w}x{h}, not {self.config.width_px}x{self.config.height_px}")
        image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if self.config.color_mode == "rgb" else bgr
        now = time.monotonic()
        return RawFrame(image=image, capture_time_s=now, read_ms=(now - t0) * 1000)

    def _close(self) -> None:
        cap, self._cap = self._cap, None
        if cap is not None:
            cap.release()
