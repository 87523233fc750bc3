# Analytic toy scenes in ClearGrasp's real layout, written under root on first use (smoke runs, tests, CI).
defaults:
  - cleargrasp
  - _self_
root: ${paths.data_dir}/toy-cleargrasp
image_size: [120, 160]
batch_size: 4
eval_batch_size: 8
num_workers: 0
prepare:
  _target_: transdiff.data.toy.ToyClearGraspData
  counts: {train: 32, val: 8, test: 8}
  seed: 0
  width: 160
  height: 120
