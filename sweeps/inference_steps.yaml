# @package _global_
# Paper table III, lower half: TransDiff trained with the target inference steps (the K-step DDIM chain inside
# the training step), K = 15, 10, 5, 2, each evaluated with K steps.
#   make sweep NAME=inference_steps ARGS='checkpoints.priors=<ckpt> checkpoints.autoencoder=<ckpt>'
# The upper half (a 20-step model evaluated with fewer steps) is the eval sweep inference_steps_direct; then
#   make tables DIRS='<this multirun dir> <inference_steps_direct multirun dir>'
defaults:
  - /train
  - override /model: transdiff
  - _self_

model:
  training_mode: target_steps
  num_inference_steps: ${model.target_steps}

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      model.target_steps: 15,10,5,2
