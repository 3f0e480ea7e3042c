# @package _global_
# The fixed-rate control loop shared by `edgeflow deploy` and the eval stage (edgeflow.control).
control:
  # Control rate in Hz: one observation and one command per period. It must equal task.record_fps
  # (a chunk's rows are 1/record_fps apart; `edgeflow config check` refuses anything else), so it
  # follows the task: the default and paper profiles record the sim task at the paper's 10 Hz.
  rate_hz: ${task.record_fps}
  # Actions executed from each chunk before the next inference; null: the policy's whole chunk.
  # Must be 1 with temporal ensembling.
  n_action_steps: null
  # ACT temporal ensembling coefficient (ACT's paper: 0.01); null: off. Valid: 0 to 1 (weights
  # exp(-coeff*i), oldest chunk first: beyond 1 only the oldest chunk counts; negative overflows).
  temporal_ensemble_coeff: null
  # When a chunk is late: "continue" the rest of the current chunk (hold when none is left) or "hold".
  on_late: continue
  # Fraction of a period the tick that asked for a chunk waits for it before falling back.
  inference_budget_fraction: 0.7
  # A camera whose newest frame is older than this (seconds) stops the loop.
  camera_timeout_s: 0.5
  # Seconds to wait for a running inference before an episode may start.
  inference_drain_timeout_s: 30.0
  # Asynchronous chunk prefetch (LeRobot's chunk_size_threshold): ask for the next chunk once the
  # queue holds at most this fraction of n_action_steps; 0: only when it is empty. In [0, 1).
  prefetch_threshold: 0.0
  # How a prefetched chunk merges with the queued actions it overlaps: weighted_average (0.3 old +
  # 0.7 new, LeRobot's default) or latest.
  aggregate: weighted_average
  safety:
    # Per-joint action min/max of the demonstrations bound every command.
    stats_path: ${paths.artifacts}/dataset/stats.json
    # Margin beyond the dataset's min/max, as a fraction of each joint's range.
    joint_margin_fraction: 0.05
    # Fastest a joint's command may move, as a fraction of its range per second (each tick: this /
    # rate_hz; 1.0 is 0.1 of the range per tick at 10 Hz); valid (0, 10]; null: no limit.
    max_joint_speed_fraction_per_s: 1.0
