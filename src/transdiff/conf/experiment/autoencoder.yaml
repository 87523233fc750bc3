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
  # bf16-mixed where bfloat16 is fast (GPU, CPU with AVX512-BF16 or AMX), else 32-true (transdiff.cli)
  precision: ${mixed_precision:${trainer.accelerator}}
  max_epochs: 3
callbacks:
  depth_panels:
    every_n_epochs: 1
