# Data parallel over every GPU of the node (trainer.num_nodes=N for several; under SLURM use the submitit launcher).
defaults:
  - default
accelerator: gpu
devices: -1
num_nodes: 1
strategy: ddp
sync_batchnorm: true
precision: bf16-mixed
