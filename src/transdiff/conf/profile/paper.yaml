# @package _global_
# large, for GPU training: generate it sharded on a cluster (num_shards, shard_index, hydra/launcher=slurm)
profile: paper
num_scenes: 50000
width: 640
height: 480
spp: 128
scene:
  variants_per_shape: 24
