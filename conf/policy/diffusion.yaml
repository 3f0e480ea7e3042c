# LeRobot's Diffusion Policy (lerobot.policies.diffusion.DiffusionConfig) at the seed's budget;
# profiles shrink it. edgeflow.training.config.DiffusionPolicyConfig documents each key.
name: diffusion
# Optimizer steps (the seed: 200k) and samples per step (the seed: 8).
steps: 200000
batch_size: 8
# Observation history, generated horizon and executed actions (LeRobot's defaults).
n_obs_steps: 2
horizon: 64
n_action_steps: 32
vision_backbone: resnet18
# Backbone init: null = random (nothing is downloaded); or a local torchvision ResNet state-dict file.
backbone_weights_path: null
crop_ratio: 1.0
# Group norm instead of batch norm: LeRobot's choice for a randomly initialised backbone.
use_group_norm: true
spatial_softmax_num_keypoints: 32
down_dims: [512, 1024, 2048]
kernel_size: 5
n_groups: 8
diffusion_step_embed_dim: 128
noise_scheduler_type: DDPM
num_train_timesteps: 100
num_inference_steps: null
# LeRobot's DP preset (Adam, cosine schedule with warm-up).
lr: 0.0001
weight_decay: 1.0e-06
warmup_steps: 500
