# Geometry priors: checkpoints by the priors' validation loss, no depth panels (they predict no depth).
# depth_metrics stays (the train flow requires it); it skips steps that return no depth.
defaults:
  - default
  - _self_
model_checkpoint:
  monitor: val/priors/loss
depth_panels: null
