# @package _global_
# make sweep NAME=baselines [ARGS='data=transcg data.root=...']: every method that exists, one job each.
defaults:
  - /train
  - _self_

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      model: raw,regression,cleargrasp_oracle
