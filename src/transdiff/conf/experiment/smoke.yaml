# @package _global_
# The regression baseline on the toy ClearGrasp-layout set, in about a minute on a laptop CPU:
#   make train ARGS='experiment=smoke'
defaults:
  - override /data: toy
  - override /model: regression
  - override /trainer: cpu
  - override /logger: csv

task_name: smoke
model:
  net:
    widths: [16, 32, 64]
trainer:
  max_epochs: 4
  log_every_n_steps: 2
callbacks:
  last_checkpoint:
    every_n_train_steps: 4
  depth_panels:
    every_n_epochs: 2
