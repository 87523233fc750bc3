# transdiff-refine: the initially refined depth of every sample, cached for the diffusion stage.
#   transdiff-refine data=synthetic checkpoints.priors=outputs/priors/runs/<stamp>/checkpoints/<best>.ckpt
#   transdiff-refine model=cleargrasp_oracle          # ground-truth priors
# A cache made by other priors (checkpoint content) or settings is refused: overwrite=true rebuilds it.
defaults:
  - _self_
  - data: synthetic
  - model: cleargrasp
  - checkpoints: default
  - paths: default
  - hydra: default

task_name: refine
out_dir: ${data.root}/refined
splits: [train, val, test]
batch_size: 4
overwrite: false
