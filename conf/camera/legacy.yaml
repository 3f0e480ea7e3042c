# OpenCV VideoCapture: decode into host memory, colour conversion, copy (LeRobot's OpenCV camera).
# Fields: edgeflow.sensing.config.CameraConfig. The camera-bench matrix overrides backend per item.
# Every other setting is gstreamer.yaml's: one place for them (max_buffers is unused here).
defaults:
  - gstreamer
  - _self_

backend: legacy
