"""``gstreamer``: one GStreamer pipeline per camera ending in ``appsink max-buffers=2 drop=true``,
pulled by a background reader thread (latest-frame hand-off, see edgeflow.sensing.camera).

    source ! caps pinned to size and rate ! decode ! conversion/scaling ! appsink

:func:`pipeline_description` builds the string for each source:

- ``v4l2`` (a USB camera on x86 or any Linux): ``v4l2src`` → ``image/jpeg`` at the size and rate →
  ``jpegdec`` (or raw ``YUY2``) → ``videoconvert`` to RGB.
- ``jetson_nvmm``: ``nvv4l2camerasrc`` into NVMM memory → ``nvvidconv`` (the VIC engine does the
  colour conversion) → RGBA in system memory; the alpha byte is dropped in the single copy out.
- ``jetson_mjpeg``: ``v4l2src`` MJPEG → ``nvv4l2decoder mjpeg=1`` (hardware JPEG decode, NVMM) →
  ``nvvidconv`` → RGBA.
- ``http_mjpeg``: ``souphttpsrc`` (live, arrival-timestamped) → ``multipartdemux`` → ``jpegdec`` →
  ``videoconvert ! videoscale`` to the pinned size. The rate is the stream's own (an HTTP stream
  has no negotiable rate); the bench's paced source sends exactly ``fps``.
- ``test``: ``videotestsrc is-live=true`` at the pinned size and rate (no decode).

The capture timestamp of a frame is its buffer's running time plus the pipeline's base time on
GStreamer's system clock (CLOCK_MONOTONIC, as ``time.monotonic``): for v4l2 sources, when the
driver filled the buffer; for HTTP, when its bytes arrived.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from edgeflow.core.optional import require
from edgeflow.sensing.camera import CameraError, RawFrame, StreamEnded, ThreadedCamera
from edgeflow.sensing.config import CameraConfig, check_device_string
from edgeflow.sensing.registry import CAMERAS

log = logging.getLogger(__name__)

_gst_lock = threading.Lock()
_Gst = None


def gst():
    """The initialised ``Gst`` module (PyGObject), imported on first use."""
    global _Gst
    with _gst_lock:
        if _Gst is None:
            gi = require("gi", "the gstreamer camera backend")
            try:
                gi.require_version("Gst", "1.0")
            except ValueError as exc:
                from edgeflow.core.errors import MissingDependencyError

                raise MissingDependencyError(
                    f"GStreamer's introspection data is missing ({exc}); fix: apt-get install gir1.2-gstreamer-1.0"
                ) from exc
            from gi.repository import Gst

            Gst.init(None)
            _Gst = Gst
    return _Gst


def _appsink(cfg: CameraConfig) -> str:
    # sync=false: hand frames over as they are decoded, not on the pipeline clock; drop=true with
    # max-buffers: a slow reader loses the oldest frames, never queues behind them.
    return f"appsink name=sink max-buffers={cfg.max_buffers} drop=true sync=false emit-signals=false enable-last-sample=false"


def pipeline_description(cfg: CameraConfig, device: str = "") -> str:
    """The gst-launch description of ``cfg``'s pipeline (ends in an appsink named ``sink``)."""
    device = device or cfg.device
    w, h, fps = cfg.width_px, cfg.height_px, cfg.fps
    fmt = "RGB" if cfg.color_mode == "rgb" else "BGR"
    raw_out = f"videoconvert ! video/x-raw,format={fmt},width={w},height={h}"
    if cfg.source == "test":
        head = f"videotestsrc is-live=true pattern=ball ! video/x-raw,width={w},height={h},framerate={fps}/1"
        return f"{head} ! {raw_out} ! {_appsink(cfg)}"
    if cfg.source in ("v4l2", "jetson_nvmm", "jetson_mjpeg", "http_mjpeg") and not device:
        raise CameraError(f"source={cfg.source} needs a device (path or URL); set camera.device")
    try:  # also a device given here (camera_bench.devices), not only camera.device
        check_device_string(device, cfg.source, "device")
    except ValueError as exc:
        raise CameraError(str(exc)) from None
    if cfg.source == "v4l2":
        src = f"v4l2src device={device} do-timestamp=true"
        if cfg.pixel_format == "mjpeg":
            return f"{src} ! image/jpeg,width={w},height={h},framerate={fps}/1 ! jpegdec ! {raw_out} ! {_appsink(cfg)}"
        return f"{src} ! video/x-raw,format=YUY2,width={w},height={h},framerate={fps}/1 ! {raw_out} ! {_appsink(cfg)}"
    nv_out = f"nvvidconv ! video/x-raw,format=RGBA,width={w},height={h}"
    if cfg.source == "jetson_nvmm":
        return (
            f"nvv4l2camerasrc device={device} ! video/x-raw(memory:NVMM),format=UYVY,width={w},height={h},"
            f"framerate={fps}/1 ! {nv_out} ! {_appsink(cfg)}"
        )
    if cfg.source == "jetson_mjpeg":
        return (
            f"v4l2src device={device} io-mode=2 do-timestamp=true ! image/jpeg,width={w},height={h},framerate={fps}/1 "
            f"! nvv4l2decoder mjpeg=1 ! {nv_out} ! {_appsink(cfg)}"
        )
    if cfg.source == "http_mjpeg":
        timeout_s = max(1, round(cfg.connect_timeout_ms / 1000))
        return (
            f"souphttpsrc location={device} is-live=true do-timestamp=true timeout={timeout_s} retries=0 "
            f"! multipartdemux single-stream=true ! image/jpeg ! jpegdec ! videoscale ! {raw_out} ! {_appsink(cfg)}"
        )
    raise CameraError(f"source={cfg.source} has no GStreamer pipeline")  # config validation prevents this


@CAMERAS.register("gstreamer")
class GStreamerCamera(ThreadedCamera):
    """GStreamer appsink capture (see the module docstring)."""

    backend = "gstreamer"

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.description = pipeline_description(self.config, self.device)
        self._Gst = gst()
        self._pipeline = None
        self._sink = None
        self._bus = None
        # RGBA from nvvidconv is cut to 3 channels in the copy out.
        self._channels_in = 4 if self.config.source in ("jetson_nvmm", "jetson_mjpeg") else 3

    def _open(self) -> None:
        Gst = self._Gst
        try:
            pipeline = Gst.parse_launch(self.description)
        except Exception as exc:  # GLib.Error: a missing element or a bad description
            raise CameraError(
                f"camera {self.name}: bad GStreamer pipeline ({exc}): {self.description}"
            ) from exc
        bus = pipeline.get_bus()
        ret = pipeline.set_state(Gst.State.PLAYING)
        if ret == Gst.StateChangeReturn.FAILURE:
            why = self._bus_error(bus) or "state change to PLAYING failed"
            pipeline.set_state(Gst.State.NULL)
            raise CameraError(f"camera {self.name}: cannot start {self.device or self.config.source}: {why}")
        ret, _, _ = pipeline.get_state(int(self.config.connect_timeout_ms * Gst.MSECOND))
        if ret == Gst.StateChangeReturn.FAILURE:
            why = self._bus_error(bus) or "pipeline did not reach PLAYING"
            pipeline.set_state(Gst.State.NULL)
            raise CameraError(f"camera {self.name}: cannot start {self.device or self.config.source}: {why}")
        self._pipeline, self._sink, self._bus = pipeline, pipeline.get_by_name("sink"), bus

    def _bus_error(self, bus) -> str:
        Gst = self._Gst
        msg = bus.pop_filtered(Gst.MessageType.ERROR | Gst.MessageType.EOS)
        if msg is None:
            return ""
        if msg.type == Gst.MessageType.EOS:
            return "end of stream"
        err, _debug = msg.parse_error()
        return err.message

    def _grab(self, timeout_s: float) -> RawFrame | None:
        Gst = self._Gst
        sink = self._sink
        if sink is None:
            raise StreamEnded("pipeline closed")
        t0 = time.monotonic()
        sample = sink.emit("try-pull-sample", int(timeout_s * Gst.SECOND))
        if sample is None:
            why = self._bus_error(self._bus)
            if why or sink.get_property("eos"):
                raise StreamEnded(why or "end of stream")
            return None
        buf = sample.get_buffer()
        s = sample.get_caps().get_structure(0)
        w, h = s.get_value("width"), s.get_value("height")
        ok, info = buf.map(Gst.MapFlags.READ)
        if not ok:
            raise StreamEnded("cannot map buffer")
        try:
            # PyGObject hands the mapped memory out as a bytes copy: that is the one copy out of
            # GStreamer; the array is a read-only view of it (row stride may be padded to 4 bytes).
            data = info.data
        finally:
            buf.unmap(info)
        c = self._channels_in
        stride = len(data) // h
        image = np.ndarray((h, w, c), np.uint8, buffer=data, strides=(stride, c, 1))
        if c == 4:
            image = np.ascontiguousarray(image[..., :3])
        capture_s = time.monotonic()
        if buf.pts != Gst.CLOCK_TIME_NONE and self._pipeline is not None:
            capture_s = (self._pipeline.get_base_time() + buf.pts) / 1e9
        return RawFrame(image=image, capture_time_s=capture_s, read_ms=(time.monotonic() - t0) * 1000)

    def _close(self) -> None:
        pipeline, self._pipeline, self._sink, self._bus = self._pipeline, None, None, None
        if pipeline is not None:
            pipeline.set_state(self._Gst.State.NULL)
