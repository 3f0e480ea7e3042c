# One GStreamer pipeline per camera ending in appsink (max-buffers=2 drop=true), latest-frame hand-off.
backend: gstreamer
