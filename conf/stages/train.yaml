# @package _global_
# The training loop of train@act / train@diffusion (each policy's size and budget: conf/policy/*).
train:
  # Resumable checkpoint cadence (steps) and how many to keep per run.
  checkpoint_every_steps: 5000
  keep_checkpoints: 2
  # Loss / throughput logging cadence (steps): MLflow curves and loss.csv for dvc plots.
  log_every_steps: 200
  # Resume from the newest checkpoint of the same run (same policy config, seed and dataset).
  resume: true
  # auto = CUDA when present, else CPU.
  device: auto
  # DataLoader worker processes (0: in the training process).
  num_workers: 0
  # Torch intra-op threads on CPU (0: torch's default).
  torch_threads: 0
  # Resumable checkpoints live outside the stage's DVC out (DVC deletes outs before it runs a stage).
  checkpoints_dir: ${paths.artifacts}/train/checkpoints
  # Stop at this much training wall time (s) with a checkpoint and a complete output (0 = no limit).
  max_wall_s: 0
  # How the stage starts its processes: none = this process (or the `accelerate launch` that started it);
  # accelerate = the stage relaunches itself under `accelerate launch --num_processes <num_processes>`.
  launcher: none
  # Training processes of the run (one per GPU; CPU: processes over gloo); must equal the launch's world
  # size. Effective batch = policy.<name>.batch_size (per process) x num_processes (recorded in train.json).
  num_processes: 1
  # Learning rate for the effective batch: none (policy.<name>.lr as given), linear (x num_processes), sqrt.
  lr_scaling: none
  # Training health (ACT): at every checkpoint the policy runs on the first frames of this many held-out
  # episodes; a checkpoint whose backbone is dead or whose first chunk ignores the image is "blind".
  health_frames: 10
  # Stop the stage after this many blind checkpoints in a row (0: only warn). Checkpoints are kept.
  blind_checkpoints: 5
  # Blind below: fraction of the feature map > 0; its spread across frames (std / mean |value|); the
  # first chunk's spread across frames over the demonstrations' (edgeflow.training.health).
  health_min_positive_fraction: 0.01
  health_min_feature_spread: 0.01
  health_min_chunk_spread_ratio: 0.1
