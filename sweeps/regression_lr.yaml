# @package _global_
# make sweep NAME=regression_lr: learning rate x loss weighting of the regression baseline.
defaults:
  - /train
  - _self_

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      model.optimizer.lr: 3e-4,1e-3
      model.loss.gradient_weight: 0.0,0.5
