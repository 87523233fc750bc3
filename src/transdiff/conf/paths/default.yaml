# The repository root when launched from it (make does); set PROJECT_ROOT to run from elsewhere.
root_dir: ${oc.env:PROJECT_ROOT,${hydra:runtime.cwd}}
data_dir: ${paths.root_dir}/data
log_dir: ${paths.root_dir}/outputs
# this run's directory (Hydra's): checkpoints, logs, metrics.json, panels, predictions
output_dir: ${hydra:runtime.output_dir}
