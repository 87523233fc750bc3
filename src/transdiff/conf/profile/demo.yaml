# @package _global_
# the small set of `make demo` (about 3 minutes on 2 cores)
profile: demo
num_scenes: 80
width: 160
height: 120
spp: 16
scene:
  variants_per_shape: 2
