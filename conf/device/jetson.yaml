# Device-bound stages run on a Jetson reached by an SSH host alias from ~/.ssh/config.
kind: ssh
host: jetson
memory_budget_mb: 8192
