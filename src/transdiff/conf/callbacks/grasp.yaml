# The default callbacks and a grasp rollout: every N validation epochs, on rank 0, a few grasp-benchmark scenes
# with the model being trained (transdiff.callbacks.grasp_rollout.GraspRolloutCallback); logs grasp/sr, grasp/dr, ...
#   make train ARGS='experiment=transdiff callbacks=grasp callbacks.grasp_rollout.every_n_epochs=2'
defaults:
  - default
  - _self_
grasp_rollout:
  _target_: transdiff.callbacks.grasp_rollout.GraspRolloutCallback
  every_n_epochs: 5
  num_scenes: 3
  # attempts.csv, rounds.csv, strips per rollout: <run>/grasp_rollouts/epochNNN
  out_dir: ${paths.output_dir}/grasp_rollouts
  # transdiff.grasp.rollout.GraspBenchmarkConfig fields (conf/grasp.yaml's benchmark node has them all)
  benchmark:
    num_scenes: 3
    seed: 0
    cache_dir: ${paths.data_dir}/synthetic-cpu/.cache
    strip_scenes: 1
