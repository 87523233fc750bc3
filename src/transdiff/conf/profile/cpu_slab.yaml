# @package _global_
# the cpu set of generator 1.2 (the published weights of 2026-12-21 were trained on it), pixel for pixel: one
# 1.6 m textured slab before the environment map, views from 35 degrees at 0.4-0.9 m, the glass-only sensor
# model, the renders as they are. The synthetic figures before the real-tabletop set were measured on its test
# split: transdiff-generate profile=cpu_slab train_scenes=0 makes just val and test (300 scenes)
profile: cpu_slab
num_scenes: 1000
width: 320
height: 240
spp: 32
