# <run>/csv/version_N/metrics.csv, one version per start or resume of the run (nothing is overwritten).
csv:
  _target_: lightning.pytorch.loggers.CSVLogger
  save_dir: ${paths.output_dir}
  name: csv
