# @package _global_
# The README's `make demo` training: the regression baseline on the small synthetic set the demo generates.
defaults:
  - override /data: synthetic
  - override /model: regression
  - override /trainer: cpu
  - override /logger: csv

task_name: demo
data:
  root: ${paths.log_dir}/demo/data
  image_size: [120, 160]
  batch_size: 8
  num_workers: 2
model:
  net:
    widths: [16, 32, 64]
trainer:
  max_epochs: 15
  log_every_n_steps: 5
callbacks:
  depth_panels:
    every_n_epochs: 5
