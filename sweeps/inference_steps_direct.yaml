# @package _global_
# Paper table III, upper half: one TransDiff checkpoint trained in the standard mode, evaluated with
# t = 20, 15, 10, 5, 2 DDIM steps (an eval sweep: no training).
#   make sweep NAME=inference_steps_direct ARGS='ckpt_path=<transdiff run>/checkpoints/<best>.ckpt data.root=...'
defaults:
  - /eval
  - _self_

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      ++model_overrides.num_inference_steps: 20,15,10,5,2
