# @package _global_
# The reference run on a 2-core CPU (README "Reference results"): the reference profile's task,
# dataset and protocol (50 scripted transfer-cube episodes of 400 steps at 50 Hz, 50 paired eval
# trials per condition), with the top camera at 120x160 and ACT at dim_model 256 so that training
# fits this CPU. shared/MEASURED.md: 5,298 steps in 55 min gave 18/20 in the simulator. The control
# loop runs at the task's 50 Hz, so the simulator runs in real time and inference latency matters.
defaults:
  - reference
  - _self_
base:
  profile: reference-cpu
task:
  image_height_px: 120
  image_width_px: 160
policy:
  act:
    # about 1 h at 1.6 steps/s (fp32, 2 threads) on a quiet machine
    steps: 5300
    dim_model: 256
    dim_feedforward: 1024
    # the recipe this profile's competent ACT (and reference-small's) was trained with: LeRobot's
    # FrozenBatchNorm2d backbone from scratch (at 120x160 it learnt to see; at 480x640 it did not)
    backbone_norm: frozen
    # a random-init backbone needs 10x LeRobot's 1e-5 (the GPU run at 1e-5 had not learnt to see the cube)
    lr: 1.0e-4
    lr_backbone: 1.0e-4
  diffusion:
    # its own budget: wall time (train.max_wall_s), not steps. The 2026-12-15 run stopped at 3,001
    # steps (about 1 h of this shared CPU over two resumed runs; results/reference/reference-cpu)
    steps: 40000
train:
  device: cpu
  num_workers: 1
  # Diffusion Policy's budget is wall time (ACT's: its steps): 1.5 h of this CPU, about what ACT takes
  max_wall_s: 5400
  # both cores. Sharing the machine: nice the other work, and note that with the kernel's session
  # autogroups on (/proc/sys/kernel/sched_autogroup_enabled) nice does not work across sessions;
  # measured 2026-12-15 under load: 6.3 s/step with autogroups on, 0.9 s/step with them off
  torch_threads: 2
# the small ACT takes milliseconds: 5 s per timing run is plenty, and the camera benchmark is not
# what this profile is about (its own numbers come from the default profile)
benchmark:
  min_duration_s: 5.0
camera_bench:
  frames_per_run: 600
  runs: 3
control:
  rate_hz: 50.0
  safety:
    # 0.1 of a joint's range per tick at 50 Hz: the speed limit this profile's results were run with
    max_joint_speed_fraction_per_s: 5.0
feasibility:
  control_rate_hz: 50.0
eval:
  # ACT vs Diffusion Policy at their own budgets: 50 paired trials each; the precision x
  # n_action_steps grid in real time (1 with temporal ensembling, 10, 100): 20 paired trials a cell.
  conditions:
    act_torch_fp32: {trials: 50}
    act_torch_fp32_n10: {policy: "${paths.artifacts}/train/act/pretrained_model", trials: 20, n_action_steps: 10}
    act_torch_fp32_te: {policy: "${paths.artifacts}/train/act/pretrained_model", trials: 20, n_action_steps: 1, temporal_ensemble_coeff: 0.01}
    engine_fp32: {trials: 20}
    engine_fp32_n10: {policy: "${paths.artifacts}/build-engine/fp32", trials: 20, n_action_steps: 10}
    engine_fp32_te: {policy: "${paths.artifacts}/build-engine/fp32", trials: 20, n_action_steps: 1, temporal_ensemble_coeff: 0.01}
    engine_fp16: {trials: 20}
    engine_fp16_n10: {policy: "${paths.artifacts}/build-engine/fp16", trials: 20, n_action_steps: 10}
    engine_fp16_te: {policy: "${paths.artifacts}/build-engine/fp16", trials: 20, n_action_steps: 1, temporal_ensemble_coeff: 0.01}
    engine_bf16: {policy: "${paths.artifacts}/build-engine/bf16", trials: 20}
    engine_bf16_n10: {policy: "${paths.artifacts}/build-engine/bf16", trials: 20, n_action_steps: 10}
    engine_bf16_te: {policy: "${paths.artifacts}/build-engine/bf16", trials: 20, n_action_steps: 1, temporal_ensemble_coeff: 0.01}
    engine_int8: {trials: 20}
    engine_int8_n10: {policy: "${paths.artifacts}/build-engine/int8", trials: 20, n_action_steps: 10}
    engine_int8_te: {policy: "${paths.artifacts}/build-engine/int8", trials: 20, n_action_steps: 1, temporal_ensemble_coeff: 0.01}
    diffusion_torch_fp32: {trials: 50}
  lerobot_client_episodes: 50
