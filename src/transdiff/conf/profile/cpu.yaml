# @package _global_
# the default benchmark set: enough for the models to learn, at the paper's 320x240; ~30 min on 2 cores
profile: cpu
num_scenes: 1000
width: 320
height: 240
spp: 32
