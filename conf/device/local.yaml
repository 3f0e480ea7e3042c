# Device-bound stages run in place on this machine.
kind: local
# Memory the device may use for the policy at inference (the seed's Orin Nano: 8 GB shared).
memory_budget_mb: 8192
