# @package _global_
# Train the geometry priors (mask, boundaries, normals) that model=cleargrasp loads:
#   make train ARGS='experiment=priors data=cleargrasp data.root=...'
# metrics.json then holds val_priors / test_priors (mask IoU, boundary F1, normal errors, losses).
defaults:
  - override /model: priors
  - override /callbacks: priors

task_name: priors
optimized_metric: val/priors/loss
