# @package _global_
# The GPU reference run (README "Reference results"): the ACT sim recipe — 50 scripted transfer-cube
# episodes of 400 steps at 50 Hz, the top camera at 480x640 — ACT at the seed's size trained on a GPU,
# Diffusion Policy at twice ACT's steps, and the seed's measurement protocol with 50 paired eval
# trials per condition. Training belongs on a CUDA machine (train.device: auto picks it).
base:
  profile: reference
task:
  cameras: [top]
  image_height_px: 480
  image_width_px: 640
collect:
  episodes: 50
policy:
  act:
    steps: 20000
    batch_size: 8
    # LeRobot's 1e-5 assumes an ImageNet backbone; with a random-init one (no downloads here) the
    # 2026-12-15 H100 run at 1e-5 (19,361 steps) had not learnt to see the cube: 0/20 (README)
    lr: 1.0e-4
    lr_backbone: 1.0e-4
  diffusion:
    steps: 40000
    batch_size: 8
    down_dims: [128, 256, 512]
    num_inference_steps: 10
train:
  checkpoint_every_steps: 1000
  log_every_steps: 100
  num_workers: 8
select:
  eval_episodes: 20
  videos: 2
  allow_unqualified: true
fidelity_golden:
  frames: 30
benchmark:
  warmup_iters: 20
  min_duration_s: 15.0
  min_iters: 10
  repeats: 3
camera_bench:
  frames_per_run: 1800
  runs: 5
  warmup_frames: 10
export_onnx:
  parity_frames: 16
calibrate:
  samples: 100
  num_bins: 2048
  batch_size: 2
eval:
  conditions:
    act_torch_fp32: {trials: 50}
    engine_fp32: {trials: 50}
    engine_fp16: {trials: 50}
    engine_int8: {trials: 50}
    diffusion_torch_fp32: {trials: 50}
  videos_per_condition: 2
