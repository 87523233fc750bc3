# SLURM through Hydra's submitit launcher: every sweep job becomes a cluster job, e.g.
#   make sweep NAME=baselines ARGS='hydra/launcher=slurm hydra.launcher.partition=<p> trainer=ddp
#        trainer.devices=4 hydra.launcher.gpus_per_node=4 hydra.launcher.tasks_per_node=4'
# Lightning reads SLURM's environment and runs DDP across the job's tasks; a job requeued after a timeout
# continues from <run>/checkpoints/last.ckpt when launched with resume=true.
defaults:
  - submitit_slurm
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
timeout_min: 240
cpus_per_task: 8
gpus_per_node: 1
tasks_per_node: 1
mem_gb: 64
nodes: 1
max_num_timeout: 3
