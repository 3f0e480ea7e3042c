# @package _global_
feasibility:
  # Control rate in Hz: the control loop's (the seed: 10).
  control_rate_hz: ${control.rate_hz}
  # n_action_steps assessed for every engine (the seed: 1 and 100).
  n_action_steps_grid: [1, 10, 25, 50, 100]
  # blocking: a chunk is asked for when the action queue empties and must come back within
  # budget_fraction of a period (edgeflow.control's loop, LeRobot's select_action);
  # pipelined: the next chunk is inferred while the current one executes (asynchronous inference).
  execution: blocking
  # Fraction of a period the asking tick waits for its chunk: the control loop's.
  budget_fraction: ${control.inference_budget_fraction}
  # Fraction of control steps allowed to miss their deadline at a sustainable point.
  max_miss_fraction: 0.01
  # The deployed point, what a sweep varies: -S precision=... (the group) and -S control.n_action_steps=...
  precision: ${precision.name}
  n_action_steps: ${control.n_action_steps}
