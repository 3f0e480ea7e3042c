# @package _global_
camera_bench:
  # Cameras read at once (the seed: 3).
  cameras: 3
  # Control-loop ticks per run at camera.fps; each tick hands off one frame from every camera (the seed: 1800).
  frames_per_run: 1800
  # Runs per backend; metrics are the mean and spread across runs (the seed: 5).
  runs: 5
  # Ticks before each run's measurement starts (connection transients), not counted.
  warmup_frames: 10
  # Resource sampling period (ms; tegrastats' default is 1000).
  sample_interval_ms: 500.0
  # System figures from tegrastats: auto (when the binary exists), on (required), off (psutil).
  tegrastats: auto
  # One device path or URL per camera; empty: one paced MJPEG source per camera on 127.0.0.1.
  devices: []
  # JPEG quality of the paced sources' frames (~54 kB per 640x480 frame at 80, like a webcam's MJPEG).
  source_jpeg_quality: 80
  # Backends the stage may run for (dvc.yaml's camera-bench matrix lists the same).
  backends: [legacy, gstreamer]
