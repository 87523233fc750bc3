# transdiff-generate: synthetic transparent-object RGB-D data (make data = profile=cpu).
#   transdiff-generate profile=smoke out_dir=/tmp/glass
#   transdiff-generate -m profile=paper num_shards=8 shard_index='range(8)' hydra/launcher=slurm   # a cluster
# Every key and its default is a field of transdiff.synth.generate.GenerateCommand (the generator's
# GeneratorConfig, its scene: SceneConfig and sensor: transdiff.synth.sensor.SensorConfig, the depth-sensor model);
# transdiff-generate --cfg job prints them all, an unknown key is an error. The keys most often set:
#   seed, num_scenes, width, height, spp (the profiles set these), workers (processes; null = every core),
#   shard_index / num_shards, cache_dir (convex decompositions; null = <out_dir>/.cache, sets may share one),
#   variant (mitsuba: auto = llvm_ad_rgb where Dr.Jit's LLVM passes a tiny test render, else scalar_rgb with a
#   warning; $TRANSDIFF_MITSUBA_VARIANT says what auto means), contact_sheet (<out_dir>/contact_sheet.png),
#   scene.max_glasses, scene.min_elevation_deg (90 = top-down), sensor.hole_fraction ([low, high] per glass),
#   sensor=d435 (an active stereo camera's holes everywhere; conf/sensor/), scene.room, photo.enabled,
#   scene.container_probability (scenes dropped into a tote; 0 in every profile).
#   train_scenes (make only the first N train scenes of the set; val and test whole: make cpu uses 175).
defaults:
  - generate_schema
  - _self_
  - sensor: glass
  - profile: cpu
  - paths: default
  - hydra: default

out_dir: ${paths.data_dir}/synthetic-${profile}
