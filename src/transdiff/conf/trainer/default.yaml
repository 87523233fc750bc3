_target_: lightning.Trainer
default_root_dir: ${paths.output_dir}
min_epochs: 1
max_epochs: 30
max_steps: -1
# wall-time budget of the fit, DD:HH:MM:SS (null: none); make cpu's stages use it to fit in 90 minutes
max_time: null
accelerator: cpu
devices: 1
precision: 32-true
check_val_every_n_epoch: 1
log_every_n_steps: 10
num_sanity_val_steps: 2
deterministic: false
enable_progress_bar: true
