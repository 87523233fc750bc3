# @package _global_
# Paper table IV: the RVCDB conditioned on RGB + the initially refined depth (refined) vs on RGB alone (only_rgb).
#   make sweep NAME=conditioning ARGS='checkpoints.priors=<ckpt> checkpoints.autoencoder=<ckpt>'
defaults:
  - /train
  - override /model: transdiff
  - _self_

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      model.conditioning: refined,only_rgb
