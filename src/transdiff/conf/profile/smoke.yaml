# @package _global_
# a few small scenes, for tests (seconds)
profile: smoke
num_scenes: 8
width: 160
height: 120
spp: 16
scene:
  variants_per_shape: 1
  max_glasses: 3
