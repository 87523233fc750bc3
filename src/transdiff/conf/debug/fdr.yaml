# @package _global_
# one batch of train, val and test, no logger or checkpoint files
trainer:
  fast_dev_run: true
logger: null
