# transdiff-train: fit a method, test its best checkpoint, write <run>/metrics.json.
# Example: transdiff-train experiment=smoke   |   make train ARGS='model=regression data=cleargrasp'
defaults:
  - _self_
  - data: cleargrasp
  - model: regression
  - trainer: cpu
  - callbacks: default
  - logger: wandb
  - checkpoints: default
  - paths: default
  - hydra: default
  - experiment: null
  - debug: null

task_name: train
seed: 42
# test the best checkpoint after fitting
test: true
# continue <run>/checkpoints/last.ckpt (make resume RUN=<run dir> sets this and the run dir)
resume: false
# or start from any checkpoint (weights, optimizer, step)
ckpt_path: null
# or fine-tune a published model: the parameters of the part of this weights folder with the model's stage
# (weights/cpu: transdiff, priors, regression); its config must build the same architecture
init_weights: null
# what the run returns to a sweeper (Optuna etc.)
optimized_metric: val/rmse
