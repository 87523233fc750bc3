# Metrics are computed by a callback; every evaluation loop needs depth_metrics.
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "best-epoch{epoch:03d}-step{step:06d}"
  monitor: val/rmse
  mode: min
  save_top_k: 1
  auto_insert_metric_name: false
last_checkpoint:
  # <run>/checkpoints/last.ckpt every N steps and at every epoch end: what resume continues from
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  save_last: true
  save_top_k: 0
  every_n_train_steps: 50
depth_metrics:
  _target_: transdiff.callbacks.metrics.DepthMetricsLogger
  per_subset: true
depth_panels:
  _target_: transdiff.callbacks.panels.DepthPanelLogger
  every_n_epochs: 5
  max_rows: 4
worst_glasses:
  # <run>/worst_glasses.png: crops of the test loop's glasses of largest median error
  _target_: transdiff.callbacks.worst_glasses.WorstGlasses
  count: 8
fixture_frames:
  # fixtures/<frame>/rmse and glass_median_error at every validation: the model on the public-format fixture
  # frames (a real D435 frame, a Blender render) where their folder is there (a priors training: the depth the
  # global optimization completes from its priors; a model of data.refined_cache: the fixtures' refined depth from
  # checkpoints.priors, the priors that made the cache)
  _target_: transdiff.callbacks.fixtures.FixtureEvaluation
  root: ${paths.fixtures_dir}/cleargrasp
  priors_checkpoint: ${checkpoints.priors}
