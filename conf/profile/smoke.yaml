# @package _global_
# For tests: tiny images, a couple of short episodes, seconds per stage.
base:
  profile: smoke
task:
  image_height_px: 48
  image_width_px: 64
  episode_length_s: 2.0
collect:
  episodes: 2
  workers: 1
  use_videos: false
