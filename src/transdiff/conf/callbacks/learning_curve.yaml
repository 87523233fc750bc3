# The priors' callbacks and a checkpoint every N steps, every one kept: the points of a learning curve
# (benchmarks/bench_learning_curve.py). transdiff-train experiment=priors callbacks=learning_curve data.train_frames=175
defaults:
  - priors
  - _self_
step_checkpoints:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/steps
  filename: "step{step:06d}"
  auto_insert_metric_name: false
  every_n_train_steps: 77
  save_top_k: -1
