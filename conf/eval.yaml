# transdiff-eval: test a checkpoint, or a baseline that needs none, on the test split; write <run>/metrics.json.
# Example: transdiff-eval model=raw data=cleargrasp data.root=/path/to/cleargrasp save_predictions=true
#          transdiff-eval ckpt_path=outputs/train/runs/<stamp>/checkpoints/last.ckpt data=transcg
defaults:
  - _self_
  - data: cleargrasp
  - model: raw
  - trainer: cpu
  - callbacks: eval
  - logger: none
  - paths: default
  - hydra: default
  - experiment: null
  - debug: null

task_name: eval
seed: 42
# a checkpoint written by transdiff-train; its stored config rebuilds the model (the model group is then unused)
ckpt_path: null
# write <run>/predictions/<sample>.npy (float32 metres) and predictions/index.csv
save_predictions: false
