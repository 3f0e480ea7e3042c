# @package _global_
collect:
  # Demonstrations to keep (only successful ones unless keep_failed).
  episodes: 50
  # Attempts allowed per kept episode on average (episodes x this in all) before the stage gives up.
  max_attempts_per_episode: 3
  # Keep episodes the expert failed (off: the dataset holds successes only, as in the ACT recipe).
  keep_failed: false
  # Worker processes rolling out episodes in parallel (each its own simulator and GL context).
  workers: 2
  # Store camera streams as video through LeRobot's encoder (off: PNG frames).
  use_videos: true
  # Render quality (MuJoCo); shadows and multisampling dominate render cost (shared/MEASURED.md).
  render:
    # Cast shadows (gym-aloha's XML: on, with a 4096 px shadow map).
    shadows: false
    # 4x multisample anti-aliasing (gym-aloha's XML: on).
    multisample: false
    # Shadow map side in pixels (power of two; used only with shadows).
    shadow_size_px: 1024
