# LeRobot's ACT (lerobot.policies.act.ACTConfig) at the seed's size and budget; profiles shrink it.
# edgeflow.training.config.ACTPolicyConfig documents each key.
name: act
# Optimizer steps (the seed: 100k) and samples per step (the seed: 8).
steps: 100000
batch_size: 8
# Actions per predicted chunk and actions executed from it before re-querying.
chunk_size: 100
n_action_steps: 100
vision_backbone: resnet18
# Backbone init: null = random (nothing is downloaded); or a local torchvision ResNet state-dict file.
backbone_weights_path: null
# Backbone normalization: frozen (LeRobot's FrozenBatchNorm2d), batch (trainable BatchNorm2d, saved as
# FrozenBatchNorm2d: a stock LeRobot ACT) or group (GroupNorm); null = batch from scratch, frozen with
# backbone_weights_path.
backbone_norm: null
dim_model: 512
n_heads: 8
dim_feedforward: 3200
n_encoder_layers: 4
n_decoder_layers: 1
use_vae: true
latent_dim: 32
n_vae_encoder_layers: 4
kl_weight: 10.0
dropout: 0.1
# LeRobot's ACT preset (AdamW, no scheduler).
lr: 1.0e-05
lr_backbone: 1.0e-05
weight_decay: 0.0001
