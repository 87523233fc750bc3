# The repository root when launched from it (make does); set PROJECT_ROOT to run from elsewhere.
root_dir: ${oc.env:PROJECT_ROOT,${hydra:runtime.cwd}}
data_dir: ${paths.root_dir}/data
log_dir: ${paths.root_dir}/outputs
# the public-format sample frames (ClearGrasp's, TransCG's) beside the checkout, or $TRANSDIFF_FIXTURES
fixtures_dir: ${oc.env:TRANSDIFF_FIXTURES,${paths.root_dir}/../shared/fixtures}
# this run's directory (Hydra's): checkpoints, logs, metrics.json, panels, predictions
output_dir: ${hydra:runtime.output_dir}
