# @package _global_
# The seed's full-size configuration: three 480x640 cameras (train on a GPU).
base:
  profile: paper
task:
  image_height_px: 480
  image_width_px: 640
collect:
  episodes: 50
fidelity_golden:
  frames: 30
benchmark:
  warmup_iters: 20
  min_duration_s: 15.0
  min_iters: 10
  repeats: 3
camera_bench:
  # the seed's workload, ~15 min per backend
  frames_per_run: 1800
  runs: 5
  warmup_frames: 10
export_onnx:
  parity_frames: 16
calibrate:
  samples: 100
  num_bins: 2048
  # 3x480x640 activations are large: feed the calibrator 2 samples at a time
  batch_size: 2
