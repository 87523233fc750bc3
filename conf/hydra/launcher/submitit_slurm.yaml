# SLURM: every sweep job becomes a cluster job (make sweep NAME=... ARGS='hydra/launcher=submitit_slurm
# hydra.launcher.partition=<p> trainer=ddp trainer.devices=4 hydra.launcher.gpus_per_node=4 hydra.launcher.tasks_per_node=4').
# Lightning picks up SLURM's environment for DDP across the job's tasks.
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
timeout_min: 240
cpus_per_task: 8
gpus_per_node: 1
tasks_per_node: 1
mem_gb: 64
nodes: 1
name: ${hydra.job.name}
stderr_to_stdout: false
partition: null
qos: null
comment: null
constraint: null
exclude: null
gres: null
cpus_per_gpu: null
gpus_per_task: null
mem_per_gpu: null
mem_per_cpu: null
account: null
signal_delay_s: 120
max_num_timeout: 3
additional_parameters: {}
array_parallelism: 256
setup: null
srun_args: null
