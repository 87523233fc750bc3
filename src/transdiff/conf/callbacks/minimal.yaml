# Metrics only: no checkpoints, no pictures (quick checks).
depth_metrics:
  _target_: transdiff.callbacks.metrics.DepthMetricsLogger
  per_subset: true
