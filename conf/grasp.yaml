# transdiff-grasp: grasp evaluation in PyBullet (the paper's table VI): seeded glass scenes, the wrist camera's
# RGB-D (Mitsuba + the generator's depth-sensor model), a depth method, a CPU antipodal planner, a free-floating
# Panda hand. Writes <run>/attempts.csv (a row per attempt), rounds.csv, strips/<scene>.png, metrics.json.
#   make grasp ARGS='method=ground_truth num_scenes=20'
#   make grasp ARGS='-m method=raw,ground_truth,regression,cleargrasp,transdiff checkpoints.priors=<priors ckpt>
#                    sources.regression.checkpoint=<ckpt> sources.transdiff.checkpoint=<ckpt>'   # + grasp_table.md
defaults:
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
    # checkpoint, then the fields of transdiff.pipeline.PipelineSettings
    checkpoint: null   # a TransDiff checkpoint (TransDiffPipeline.from_checkpoint)
    num_inference_steps: null  # DDIM steps (null: the model's)
    num_samples: null  # chains per frame; > 1 gives the uncertainty the planner's score uses (null: the model's)
    # the sensor's depth wherever it is valid outside the predicted glass mask (ClearGrasp's rule), TransDiff's inside
    keep_raw_outside_mask: true

benchmark:
  num_scenes: ${num_scenes}
  seed: ${seed}
  # auto: path-trace the RGB only for methods that look at it (raw / ground truth then skip it); true: always,
  # so that every method sees the same raw depth (the sensor favours specular highlights for surface hits)
  render_rgb: auto
  spp: 32
  variant: auto              # mitsuba: auto | scalar_rgb | llvm_ad_rgb
  threads: null              # Dr.Jit threads (null: every core)
  # V-HACD decompositions of the glasses, content-addressed: shared with `make data`'s set
  cache_dir: ${paths.data_dir}/synthetic-cpu/.cache
  max_consecutive_failures: 2
  max_attempts: null         # per round (null: 2 x objects + 2)
  use_uncertainty: true      # pass the method's uncertainty (TransDiff with num_samples > 1) to the planner
  strip_scenes: 3            # picture strips of the first scenes' attempts
  scene:
    min_objects: 1
    max_objects: 5
    # the generator's 8 known shapes (transdiff.synth.glassware.KNOWN_SHAPES), the paper's 8 objects
    shapes: [tumbler, wine_glass, bottle, water_bottle, jar, bowl, beaker, square_bottle]
    mode: packed             # packed: upright, random yaw, no overlap | pile: dropped, some on their side
    variants_per_shape: 6    # the cpu profile's: the known glasses of its training set
    half_extent: 0.14        # m, glass centres within this of the table centre
    clearance: 0.04          # m between glasses (packed)
    side_probability: 0.25   # pile
    width: 320
    height: 240
    min_elevation_deg: 40    # the wrist camera, one view per round
    max_elevation_deg: 60
    min_distance: 0.45
    max_distance: 0.6
  planner:
    num_seeds: 300
    approach_angles: 12
    friction: 0.5            # the cone's half-angle is atan(friction)
    silhouette_tilt_deg: 25
    width_margin: 0.005
    min_contact_length: 0.01
    min_object_between: 0.7
    max_evaluations: 600
    # (uncertainty_weight: the score penalty per metre of the method's uncertainty at the contacts, 20 by
    # default in transdiff.grasp.planner.PlannerConfig, 0 uncertainty-blind)
    max_contact_uncertainty: null
    seed: ${seed}
  gripper:
    pregrasp_distance: 0.05
    lift_height: 0.1
    min_finger_width: 0.004
    min_raise: 0.05
    allow_contact: true
  # the depth-sensor model (transdiff.synth.sensor.SensorConfig); {} = the generator's settings
  sensor: {}

hydra:
  callbacks:
    grasp_table:
      _target_: transdiff.grasp.report.GraspTableCallback
