# @package _global_
# `make run`: the whole pipeline in about 20 minutes on a 2-core CPU, small images.
base:
  profile: default
task:
  image_height_px: 96
  image_width_px: 128
collect:
  episodes: 20
