# @package _global_
# overfit a few batches: a model that cannot must have a bug
trainer:
  overfit_batches: 2
  max_epochs: 50
data:
  augment: null
