# Device-bound stages run in place on this machine.
kind: local
# SSH host alias of the device (unused when local).
host: ""
# A pool of devices for concurrent stages (unused when local); see conf/device/jetson.yaml.
hosts: []
pool_wait_s: 0
# Memory the device may use for the policy at inference (the seed's Orin Nano: 8 GB shared).
memory_budget_mb: 8192
# The remote-only keys (see conf/device/jetson.yaml) keep their defaults here so that
# `-S device.kind=ssh -S device.host=…` works without switching the group.
ssh_config: ""
ssh_options: []
host_key_checking: "yes"
connect_timeout_s: 10
keepalive_s: 10
multiplex: true
workdir: edgeflow
python: python3
venv: venv
retries: 4
backoff_s: 1.0
backoff_max_s: 30.0
keep_runs: 3
stage_timeout_s: 14400.0
orphan_timeout_s: 0
