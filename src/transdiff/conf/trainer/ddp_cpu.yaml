# DDP rehearsal on a CPU machine: 2 processes, gloo backend (what the tests run).
defaults:
  - default
accelerator: cpu
devices: 2
strategy: ddp_spawn
