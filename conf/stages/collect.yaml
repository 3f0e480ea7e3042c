# @package _global_
collect:
  # Demonstrations to keep (only successful ones unless keep_failed).
  episodes: 50
  # Attempts allowed per kept episode before the stage gives up (failed expert rollouts are dropped).
  max_attempts_per_episode: 3
  # Keep episodes the expert failed (off: the dataset holds successes only, as in the ACT recipe).
  keep_failed: false
  # Worker processes rolling out episodes in parallel.
  workers: 2
  # Store camera streams as video through LeRobot's encoder (off: PNG frames).
  use_videos: true
  # Render quality (MuJoCo); shadows and multisampling dominate render cost (shared/MEASURED.md).
  render:
    shadows: false
    multisample: false
    shadow_size_px: 1024
