# transdiff-generate: synthetic transparent-object RGB-D data (make data = profile=cpu).
#   transdiff-generate profile=smoke out_dir=/tmp/glass
#   transdiff-generate -m profile=paper num_shards=8 shard_index='range(8)' hydra/launcher=slurm   # a cluster
defaults:
  - _self_
  - profile: cpu
  - paths: default
  - hydra: default

task_name: generate
out_dir: ${paths.data_dir}/synthetic-${profile}
seed: 0
shard_index: 0
num_shards: 1
# worker processes; null = every core
workers: null
# convex decompositions of the glasses; null = <out_dir>/.cache (sets may share one)
cache_dir: null
# mitsuba variant: auto (llvm_ad_rgb where Dr.Jit's LLVM passes a tiny test render, else scalar_rgb with a warning;
# $TRANSDIFF_MITSUBA_VARIANT, where set, says what auto means), scalar_rgb, llvm_ad_rgb
variant: auto
split_fractions: {train: 0.7, val: 0.1, test-known: 0.1, test-novel: 0.1}
# boundary labels: a depth jump (m) that makes an occlusion boundary, and the line half-width (px)
boundary_jump: 0.01
boundary_thickness_px: 1
boundary_self_jump: 0.02     # m: a glass pixel next to the same glass this much farther is an occlusion boundary (a rim over its inside)
# a picture of the first samples of every split, <out_dir>/contact_sheet.png
contact_sheet: true

scene:
  min_glasses: 1
  max_glasses: 5
  max_distractors: 2
  side_probability: 0.25   # glasses dropped lying on their side
  spread: 0.14             # half-width (m) of the drop area on the table
  variants_per_shape: 6    # proportions per shape (their convex decompositions are cached in <out_dir>/.cache)
  min_distance: 0.4        # camera distance (m) to the objects
  max_distance: 0.9
  min_elevation_deg: 35    # 90 = top-down
  max_elevation_deg: 90
  horizontal_fov_deg: 60

# depth-sensor model (transdiff.synth.sensor.SensorConfig): fractions are drawn per glass object
sensor:
  hole_fraction: [0.2, 0.6]
  see_through_fraction: [0.2, 0.5]
  surface_noise_std: 0.008      # m, glass-surface hits
  edge_band_px: 2               # surface hits favour the silhouette band ...
  highlight_luminance: 0.85     # ... and specular highlights
  patch_sigma_px: 2.5           # size of the failure patches
  noise_base: 0.0005            # m; std = base + quadratic * z^2 everywhere
  noise_quadratic: 0.0015
  quantisation: 0.001           # m (1 mm depth unit)
  edge_threshold: 0.02          # m jump that makes a depth edge
  edge_dropout_probability: 0.4
  min_depth: 0.15
  max_depth: 3.0
