# @package _global_
# For tests: tiny images, a couple of short episodes, seconds per stage.
base:
  profile: smoke
task:
  image_height_px: 48
  image_width_px: 64
  episode_length_s: 2.0
collect:
  episodes: 2
  workers: 1
  use_videos: false
  # A 2 s episode is too short for the expert's 8 s plan: keep what it records.
  keep_failed: true
fidelity_golden:
  frames: 4
benchmark:
  warmup_iters: 2
  min_duration_s: 0.3
  min_iters: 3
  repeats: 2
  peak:
    sizes: [128, 256]
    min_duration_s: 0.1
camera_bench:
  # seconds
  frames_per_run: 15
  runs: 2
  warmup_frames: 3
export_onnx:
  parity_frames: 4
calibrate:
  samples: 8
  # a real (small) bin count keeps entropy real and the test fast
  num_bins: 128
