# One GStreamer pipeline per camera ending in appsink (max-buffers=2 drop=true), latest-frame hand-off.
# Fields: edgeflow.sensing.config.CameraConfig, whose defaults are these (tests/sensing/test_config.py).
# legacy.yaml takes every setting from here. The camera-bench matrix overrides backend per item.
backend: gstreamer
# Where frames come from: http_mjpeg (a URL; the bench serves paced MJPEG on 127.0.0.1), v4l2 (USB
# camera), jetson_nvmm (nvv4l2camerasrc into NVMM), jetson_mjpeg (v4l2src + hardware JPEG decode), test.
source: http_mjpeg
# Device path (/dev/video0) or URL; empty where the caller gives one per camera (camera_bench.devices).
device: ""
# Frame rate (fps) and size handed out (pixels): the seed's 10 fps, 640x480.
fps: 10
width_px: 640
height_px: 480
# What a USB camera sends: mjpeg (decoded on the host) or yuyv (raw).
pixel_format: mjpeg
# Channel order handed out (LeRobot's default: rgb).
color_mode: rgb
# A frame older than this at hand-off is flagged stale (ms).
stale_after_ms: 250.0
# The reader reports a stall when no frame arrived for this long (ms).
stall_timeout_ms: 1000.0
# Opening the source and its first frame may take this long (ms).
connect_timeout_ms: 5000.0
# Reconnect attempts after a disconnect, and the pause between them (ms).
reconnect_attempts: 3
reconnect_interval_ms: 500.0
# A stall longer than this is handled as a disconnect and reconnected (ms; 0: keep waiting).
reconnect_after_stall_ms: 3000.0
# appsink queue depth (gstreamer only): the newest N decoded frames are kept, older ones dropped.
max_buffers: 2
