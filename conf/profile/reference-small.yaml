# @package _global_
# reference-cpu's policy, task and real-time protocol (top camera 120x160, ACT dim_model 256, 50 Hz loop
# in real time on this CPU), with ACT trained on a leased GPU for many more steps than 2 CPU threads
# allow in an hour (README "Reference results"). Train with scripts/gpu/lease.sh (LEASE_HOME per run);
# evaluate here: the policy is small enough for the CPU's real-time loop, which the paper-size one is not.
defaults:
  - reference-cpu
  - _self_
base:
  profile: reference-small
policy:
  act:
    steps: 40000
train:
  device: auto
  num_workers: 6
  torch_threads: 0
  checkpoint_every_steps: 2000
  # the lease's budget; the run finalizes at whatever step it reached. The 2026-12-15 H100 run: 540 s
  # (ACT 12,891 steps beside Diffusion Policy's 13,396), then ACT resumed for 260 s more to 19,426
  max_wall_s: 540
