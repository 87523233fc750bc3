# @package _global_
# the default benchmark set: enough for the models to learn, at the paper's 320x240; ~30 min on 2 cores.
# Like real tabletops (issue: other people's frames): a room around a table of drawn size, views from 20 degrees
# and 0.35-1.1 m, an active stereo camera's depth (conf/sensor/d435.yaml), the colour camera's marks without the
# path tracer's speckle. profile=cpu_slab is the set before them (generator 1.2's cpu set, pixel for pixel)
defaults:
  - override /sensor: d435
profile: cpu
num_scenes: 1000
width: 320
height: 240
spp: 32
scene:
  room: true
  min_elevation_deg: 20
  min_distance: 0.35
  max_distance: 1.1
photo:
  enabled: true
