# @package _global_
# Closed-loop trials of every condition, interleaved and paired (edgeflow.control.trials).
eval:
  # Condition → policy (engine folder, LeRobot checkpoint or .onnx) and trial count.
  # Trial i of every condition starts from the same initial state (paired design).
  conditions:
    act_torch_fp32:
      policy: ${paths.artifacts}/train/act/pretrained_model
      trials: 5
    engine_fp32:
      policy: ${paths.artifacts}/build-engine/fp32
      trials: 5
    engine_fp16:
      policy: ${paths.artifacts}/build-engine/fp16
      trials: 5
    engine_int8:
      policy: ${paths.artifacts}/build-engine/int8
      trials: 5
    diffusion_torch_fp32:
      policy: ${paths.artifacts}/train/diffusion/pretrained_model
      trials: 3
  # Initial-state seed of trial 0 (trial i: first_seed + i).
  first_seed: 100000
  # Seed of the interleaving schedule (randomized blocks).
  schedule_seed: ${base.seed}
  # Commands per trial; null: the task's episode length at its record rate.
  max_steps: null
  # sim: simulated time is the master clock (the world advances one control period per tick; each
  # inference is computed for real and lands after eval.latency; deterministic, no sleeping);
  # wall: real time, the deployment's loop (a late tick costs the world the frames that passed).
  clock: sim
  # Inference latency on the simulated clock (a condition may set its own `latency:`).
  latency:
    # measured (this host's compute time per call), fixed (fixed_ms), trace (a benchmark.json's
    # per-call latencies, any machine's), paper (the paper's Jetson Orin Nano TensorRT latencies).
    model: measured
    # ms per inference (model=fixed).
    fixed_ms: 0.0
    # benchmark.json (or its folder) to draw from (model=trace), and its candidate (null: its engine).
    trace_path: null
    trace_candidate: null
    # Precision of the paper's latencies (model=paper; null: the condition's engine precision).
    precision: null
    # Device profile of model=paper.
    paper_device: orin_nano
    # Seed of the draws (each trial draws from this and its initial-state seed).
    seed: ${base.seed}
  # The deployability envelope: a precision x latency x n_action_steps x prefetch grid of conditions
  # (grid_<precision>_<latency>_<n>[_pfNN]), paired with the others; trials 0 turns it off.
  grid:
    # precision -> policy (engine folder or checkpoint).
    policies:
      fp32: ${paths.artifacts}/build-engine/fp32
      fp16: ${paths.artifacts}/build-engine/fp16
      int8: ${paths.artifacts}/build-engine/int8
    # Fixed latencies (ms) of the envelope's x axis.
    latency_ms: [0, 20, 50, 100, 200, 400]
    # Each precision at the paper's Jetson Orin Nano latency, and at this host's measured compute time.
    paper: true
    measured: false
    # n_action_steps of the grid (1 runs with temporal ensembling at this coefficient).
    n_action_steps: [1, 10, 25, 50, 100]
    temporal_ensemble_coeff: 0.01
    # Prefetch thresholds (0: off).
    prefetch_thresholds: [0.0]
    # Paired trials per cell; 0: no grid.
    trials: 0
  # Simulator processes running trials in parallel (0: one per two CPU cores).
  workers: 0
  # Trials per condition saved as video, and the camera shown.
  videos_per_condition: 1
  video_camera: top
  # Render quality: the one the demonstrations were collected with.
  render: ${collect.render}
  # torch device of the PyTorch conditions.
  torch_device: cpu
  # Intra-op threads per engine (null: the runtime's default).
  inference_threads: null
  # LeRobot as a client: LeRobot's own eval_policy on gym-aloha's env, same seeds, for this many
  # episodes of this condition's checkpoint (0: off; host only).
  lerobot_client_episodes: 0
  lerobot_client_condition: act_torch_fp32
