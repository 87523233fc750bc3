# @package _global_
# Stage 2 of TransDiff: the latent diffusion, conditioned on RGB and the cached initially refined depth.
#   make train ARGS='experiment=transdiff checkpoints.autoencoder=<ae ckpt> checkpoints.priors=<priors ckpt>'
# The refined-depth cache (transdiff-refine) must have been built with the same model.refiner settings.
defaults:
  - override /model: transdiff
  - override /trainer: cpu

task_name: transdiff
data:
  refined_cache: ${data.root}/refined
trainer:
  # bf16-mixed where bfloat16 is fast (GPU, CPU with AVX512-BF16 or AMX), else 32-true (transdiff.cli)
  precision: ${mixed_precision:${trainer.accelerator}}
  max_epochs: 10
  check_val_every_n_epoch: 2
callbacks:
  depth_panels:
    every_n_epochs: 2
