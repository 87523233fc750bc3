depth_metrics:
  _target_: transdiff.callbacks.metrics.DepthMetricsLogger
  per_subset: true
depth_panels:
  _target_: transdiff.callbacks.panels.DepthPanelLogger
  every_n_epochs: 1
  max_rows: 4
worst_glasses:
  # <run>/worst_glasses.png: crops of the test loop's glasses of largest median error
  _target_: transdiff.callbacks.worst_glasses.WorstGlasses
  count: 8
