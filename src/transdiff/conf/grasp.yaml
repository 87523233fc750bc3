# transdiff-grasp: grasp evaluation in PyBullet (the paper's table VI): seeded glass scenes, the wrist camera's
# RGB-D (Mitsuba + the generator's depth-sensor model), a depth method, a CPU antipodal planner, a free-floating
# Panda hand. Writes <run>/attempts.csv (a row per attempt), rounds.csv, strips/<scene>.png, metrics.json.
#   make grasp ARGS='method=ground_truth num_scenes=20'
#   make grasp ARGS='-m method=raw,ground_truth,regression,cleargrasp,transdiff checkpoints.priors=<priors ckpt>
#                    sources.regression.checkpoint=<ckpt> sources.transdiff.checkpoint=<ckpt>'   # + grasp_table.md
defaults:
  - schema/grasp_benchmark@benchmark
  - _self_
  - checkpoints: default
  - paths: default
  - hydra: default

task_name: grasp
seed: 0
# raw | ground_truth | regression | cleargrasp | transdiff
method: ground_truth
# where learned methods run (the simulation is CPU)
device: cpu
num_scenes: 120
# run only these scene indices (e.g. [0,1,2]); null = all num_scenes
scenes: null

# per-method inputs; cleargrasp and transdiff's refiner take checkpoints.priors; a null checkpoint is the shipped
# weights (weights/cpu)
sources:
  regression:
    checkpoint: null   # any depth-model checkpoint of transdiff-train (model_from_checkpoint + predict_depth)
  transdiff:
    # checkpoint, then the fields of transdiff.pipeline.PipelineSettings; null: the weights' recommended settings
    # (their weights.json `pipeline`: what transdiff-infer runs with no flags), or a checkpoint's defaults
    checkpoint: null   # a TransDiff checkpoint (TransDiffPipeline.from_checkpoint)
    num_inference_steps: null  # DDIM steps
    num_samples: null  # chains per frame; > 1 gives the uncertainty the planner's score uses
    # the sensor's depth wherever it is valid outside the predicted glass mask (ClearGrasp's rule), TransDiff's inside
    keep_raw_outside_mask: null
    # px (working resolution) the predicted glass grows by before the sensor's depth is kept beyond it
    keep_raw_margin_px: null
    # a median (px, odd; 0: off) over the predicted glass's own depth: the speckle the decoder copies from the
    # RGB's render noise fails grasps (60 scenes, weights/cpu: 5 px lifts SR 65.5 -> 75.9%, DR 79.6 -> 89.4%)
    glass_median_px: null
    precision: null

# Every benchmark key and its default is a field of transdiff.grasp.rollout.GraspBenchmarkConfig (its scene:
# grasp.scenes.GraspSceneConfig, planner: grasp.planner.PlannerConfig, gripper: grasp.gripper.GripperConfig,
# sensor: synth.sensor.SensorConfig, the generator's depth-sensor model); transdiff-grasp --cfg job prints them
# all, an unknown key is an error. The keys most often set: benchmark.render_rgb (auto: path-trace the RGB only
# for methods that look at it; true: always, so that every method sees the same raw depth), benchmark.variant,
# benchmark.scene.mode (packed | pile), benchmark.planner.uncertainty_weight (0: uncertainty-blind),
# benchmark.planner.fallback, benchmark.planner.contour_normals (false: differenced normals at outlines too),
# benchmark.gripper.allow_contact.
benchmark:
  num_scenes: ${num_scenes}
  seed: ${seed}
  # V-HACD decompositions of the glasses, content-addressed: shared with `make data`'s set
  cache_dir: ${paths.data_dir}/synthetic-cpu/.cache
  planner:
    seed: ${seed}
    # the hand the planner sweeps starts where the gripper's approach does
    pregrasp_distance: ${benchmark.gripper.pregrasp_distance}

hydra:
  callbacks:
    grasp_table:
      _target_: transdiff.grasp.report.GraspTableCallback
