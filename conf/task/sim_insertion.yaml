# ALOHA bimanual sim: the left arm grasps a socket, the right a peg, and the peg is inserted.
name: sim_insertion
robot: sim_aloha
description: Insert the peg into the socket.
env_id: gym_aloha/AlohaInsertion-v0
state_dim: 14
action_dim: 14
cameras: [top, left_wrist, right_wrist]
image_height_px: 480
image_width_px: 640
record_fps: 50
sim_fps: 50
episode_length_s: 8.0
success_reward: 4.0
extra: {}
