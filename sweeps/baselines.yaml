# @package _global_
# make sweep NAME=baselines ARGS='checkpoints.priors=<priors ckpt> checkpoints.autoencoder=<ae ckpt>'
# Every method of the paper's tables I/II, one job each: the raw sensor, the regression net, ClearGrasp (learned
# and ground-truth priors) and TransDiff. Add data.refined_cache=<transdiff-refine folder> so that TransDiff's
# training reads the refined depth instead of running the global optimization at every step.
defaults:
  - /train
  - _self_

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      model: raw,regression,cleargrasp,cleargrasp_oracle,transdiff
