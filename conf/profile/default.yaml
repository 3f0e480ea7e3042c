# @package _global_
# `make run`: the whole pipeline in about 20 minutes on a 2-core CPU, small images.
base:
  profile: default
task:
  image_height_px: 96
  image_width_px: 128
collect:
  episodes: 20
fidelity_golden:
  frames: 30
benchmark:
  warmup_iters: 5
  min_duration_s: 2.0
  min_iters: 10
  repeats: 3
  peak:
    sizes: [256, 512, 1024]
    min_duration_s: 0.5
camera_bench:
  # about 40 s per backend
  frames_per_run: 120
  runs: 3
  warmup_frames: 10
export_onnx:
  parity_frames: 16
calibrate:
  samples: 100
  # entropy threshold search is O(bins^2) per tensor: 512 bins keeps it to minutes on 2 cores
  num_bins: 512
