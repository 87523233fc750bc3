# Local parallel sweeps with Hydra's joblib launcher: n_jobs processes on this machine, one device each
# (keep trainer=cpu or gpu in sweeps; DDP and multirun do not mix in one process).
# Also available as shipped by the plugins: hydra/launcher=basic (sequential), joblib, submitit_slurm, submitit_local.
defaults:
  - joblib
n_jobs: 2
prefer: processes
