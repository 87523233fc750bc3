# Offline by default: runs land in <run>/wandb/; upload later with `wandb sync <run>/wandb/offline-run-*`.
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  project: transdiff
  name: ${task_name}
  save_dir: ${paths.output_dir}
  offline: true
  # filled from <run>/run_id, so that a resumed run continues the same dashboard entry
  id: null
  resume: allow
  log_model: false
  group: ""
  tags: []
