# @package _global_
# a short but complete run: few batches per epoch, two epochs
trainer:
  max_epochs: 2
  limit_train_batches: 4
  limit_val_batches: 2
  limit_test_batches: 2
