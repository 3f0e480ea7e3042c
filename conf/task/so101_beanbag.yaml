# The seed's real cell: a bimanual SO-101 pair moves a beanbag into a zone (teleoperated demos).
name: so101_beanbag
robot: so101_bimanual
description: Place the beanbag in the zone and release both grippers.
env_id: ""
state_dim: 12
action_dim: 12
# Head camera + two wrist cameras, 640x480 at 10 fps (the seed's sensing workload).
cameras: [head, left_wrist, right_wrist]
image_height_px: 480
image_width_px: 640
record_fps: 10
sim_fps: 10
episode_length_s: 30.0
success_reward: 1.0
extra:
  left_follower_port: /dev/ttyACM0
  right_follower_port: /dev/ttyACM1
  left_leader_port: /dev/ttyACM2
  right_leader_port: /dev/ttyACM3
  head_camera: /dev/video0
  left_wrist_camera: /dev/video2
  right_wrist_camera: /dev/video4
