# @package _global_
# Stage 1 of TransDiff: the depth autoencoder (its latent space is frozen for the diffusion stage).
#   make train ARGS='experiment=autoencoder data=synthetic'
# val/test metrics are those of the reconstructed ground truth: what the latent space loses.
defaults:
  - override /model: autoencoder
  - override /trainer: cpu

task_name: autoencoder
data:
  augment: null
trainer:
  precision: bf16-mixed
  max_epochs: 3
callbacks:
  depth_panels:
    every_n_epochs: 1
