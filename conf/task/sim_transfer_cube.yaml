# ALOHA bimanual sim (gym-aloha, MuJoCo): the right arm picks up a cube and hands it to the left arm.
name: sim_transfer_cube
robot: sim_aloha
description: Pick up the cube with the right arm and transfer it to the left arm.
env_id: gym_aloha/AlohaTransferCube-v0
state_dim: 14
action_dim: 14
# Head camera + two wrist cameras, as on the seed's cell (gym-aloha's XML defines all three).
cameras: [top, left_wrist, right_wrist]
image_height_px: 480
image_width_px: 640
# The ACT sim recipe records at the simulator's control rate; the seed's robot ran at 10 Hz.
record_fps: 50
sim_fps: 50
episode_length_s: 8.0
success_reward: 4.0
extra: {}
