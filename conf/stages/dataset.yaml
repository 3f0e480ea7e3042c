# @package _global_
dataset:
  # Fraction of episodes held out for evaluation and calibration parity checks.
  heldout_fraction: 0.2
  # At least this many held-out episodes (when the dataset has more than one).
  min_heldout_episodes: 1
