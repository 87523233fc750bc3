# make cpu: the whole cpu profile (python -m transdiff.stages cpu), about 85 min on 2 cores (89 min measured at
# 8f67206, the cores shared with other work a while; README);
# each stage a folder of out_dir; a rerun skips what is done (<stage>/stage.json) and continues an interrupted
# stage. {stage.best}: that stage's best checkpoint; {stage.dir}: its folder.
# Overrides: make cpu ARGS='train_args=[trainer=gpu] stages.priors.args=[...]'.
out_dir: outputs/cpu
data_root: data/synthetic-cpu
# cores of this machine the stages share; a stage with `cores: N` gets N torch threads
cores: 2
# added to every training stage (e.g. [trainer=gpu] or [trainer.max_time=null]); min_epochs=0 lets max_time stop
# a training inside its first epoch (Lightning trains min_epochs whatever the time)
# data.train_frames: the first 175 train frames train the priors (and the autoencoder and the regression), and
# the next 175 the denoiser, with the refined depth of priors that never saw them: trained on the priors' own
# frames, the condition is better than at test and the denoiser learns to copy it. 175 frames each because the
# priors' learning curve (README) is flat in frames: at 462 steps 175 and 700 frames both give 0.50 cm median glass
# error; the 90-minute budget goes to steps instead. A set made in full trains as one made with the data stage's cap.
train_args: [logger=csv, data.num_workers=1, trainer.min_epochs=0]
# the public-format fixture frames beside the checkout (a real ClearGrasp D435 frame and a Blender render): the
# eval-fixtures stages measure the models on frames nobody here rendered, when the folder is there
fixtures: ${oc.env:TRANSDIFF_FIXTURES,../shared/fixtures}/cleargrasp
stages:
  data:
    command: generate
    # the whole set's val and test scenes, and only the train scenes the trainings use (a later make data adds the
    # rest): 650 of the 1000 scenes, 23 min
    args: [profile=cpu, "out_dir=${data_root}", train_scenes=350]
    cores: 2
  priors:
    # first: the critical path (priors -> refined-depth cache -> TransDiff), on both cores (2.2-3.5 s a step on
    # two threads, validations included: 36 min alone on 2 threads and on one beside another training, both
    # measured 2026-12-24; max_time: a guard on a slower machine). The ImageNet-pretrained EfficientNet-Lite0
    # encoder on RGB alone, its rate a tenth of the decoder's, the glass's normals weighted: on the real fixture
    # frame its glass normals are 23 degrees off against the from-scratch UNet's 46 (README, "Pretrained
    # priors"); the raw depth as input taught the from-scratch priors our sensor model's holes, which do not
    # transfer. 462 steps: the learning curve's 154 / 308 / 462 steps gave 0.84 / 0.56 / 0.50 cm median glass
    # error (refined depth, generator 1.2's set). The mask's Dice term: a glass pixel the mask leaves out keeps
    # the raw depth of what lies behind it (README, "Which prior holds the glass back"). Seed 7: the better on
    # val of the seeds tried (README, "The set published on 2026-12-24 (third)"); the shipped priors are its run
    command: train
    cores: 2
    args: [experiment=priors, data=synthetic, "data.root=${data_root}", model.net.backbone=efficientnet_lite0,
           model.use_raw_depth=false, model.loss.glass_normals_weight=4, model.encoder_lr_scale=0.1,
           model.loss.mask_dice_weight=1.0, seed=7,
           trainer.max_steps=462, trainer.max_epochs=100,
           trainer.check_val_every_n_epoch=3, "trainer.max_time=00:00:35:00", data.train_frames=175]
    after: [data]
  refine:
    command: refine
    # the denoiser's train frames (not the priors'), and val and test
    args: [data=synthetic, "data.root=${data_root}", "checkpoints.priors={priors.best}", "out_dir={refine.dir}/cache",
           "data.train_frames=[175,350]"]
  autoencoder:
    command: train
    args: [experiment=autoencoder, data=synthetic, "data.root=${data_root}", trainer.max_epochs=3,
           "trainer.max_time=00:00:05:00", data.train_frames=175]
    after: [priors]   # not before: it would hold a core the priors need
  # TransDiff's trainings: short wall-time budgets (one core each; a step takes 15-30 s on one core). Their test
  # is most of their time: 200 frames x steps x chains
  transdiff-k2:
    # the published model: K = 2 target steps, 2 DDIM steps (its test runs the model's 5 chains; the weights run 1)
    command: train
    args: &transdiff [experiment=transdiff, data=synthetic, "data.root=${data_root}",
           "checkpoints.priors={priors.best}", "checkpoints.autoencoder={autoencoder.best}",
           "data.refined_cache={refine.dir}/cache", model.training_mode=target_steps, model.target_steps=2,
           model.num_inference_steps=2, trainer.max_epochs=40, "trainer.max_time=00:00:12:00",
           "data.train_frames=[175,350]"]
  # the ablations: the same, with the change named last (the last value of a Hydra override wins)
  transdiff:
    # full DDPM training, 5 DDIM steps, one chain at test (the steps sweep below runs its checkpoint at 20..2)
    command: train
    args: &standard [*transdiff, model.training_mode=standard, model.target_steps=null,
           model.num_inference_steps=5, model.num_samples=1, "trainer.max_time=00:00:10:00"]
  transdiff-only_rgb:
    # against transdiff: the same training (a shorter budget) and test, conditioned on RGB alone
    command: train
    args: [*standard, model.conditioning=only_rgb, "trainer.max_time=00:00:06:00"]
  regression:
    command: train
    args: [model=regression, data=synthetic, "data.root=${data_root}", trainer.max_epochs=40,
           "trainer.max_time=00:00:04:00", data.train_frames=175]
    after: [priors]
  eval-raw:
    command: eval
    args: [model=raw, data=synthetic, "data.root=${data_root}"]
    after: [priors]
  eval-cleargrasp:
    command: eval
    args: [model=cleargrasp, data=synthetic, "data.root=${data_root}", "checkpoints.priors={priors.best}"]
  eval-cleargrasp_oracle:
    command: eval
    args: [model=cleargrasp_oracle, data=synthetic, "data.root=${data_root}"]
    after: [priors]
  eval-fixtures-cleargrasp:
    # the trained priors + global optimization on the fixture frames, and TransDiff as shipped (the weights'
    # pipeline settings: the raw depth kept outside the mask, a 5 px median on the glass); after the bench, so
    # that a fault here stops nothing else
    command: eval
    requires: ${fixtures}
    after: [bench]
    args: [model=cleargrasp, data=cleargrasp, "data.root=${fixtures}", "checkpoints.priors={priors.best}"]
  eval-fixtures-transdiff:
    command: eval
    requires: ${fixtures}
    after: [bench, transdiff-k2]
    # the published TransDiff (transdiff-export takes the K = 2 stage's) as shipped: 2 steps x 1 chain (5 chains
    # gave the same figures to 0.1% on the 200 test frames, in twice the time: README, speed)
    args: ["ckpt_path={transdiff-k2.best}", data=cleargrasp, "data.root=${fixtures}",
           ++pipeline.keep_raw_outside_mask=true, ++pipeline.keep_raw_margin_px=20, ++pipeline.glass_median_px=5,
           ++pipeline.num_samples=1]
  steps:
    # paper table III, upper half: the transdiff checkpoint with 20..2 DDIM steps, one chain, on the first 48 test
    # frames (test-known; 37 DDIM steps a frame in all, 200 frames would take 25 min on one core)
    command: eval
    multirun: true
    args: ["ckpt_path={transdiff.best}", data=synthetic, "data.root=${data_root}",
           "data.refined_cache={refine.dir}/cache", "++model_overrides.num_inference_steps=20,10,5,2",
           ++model_overrides.num_samples=1, ++trainer.limit_test_batches=6]
  bench:
    command: bench
    cores: 2
    args: ["--transdiff-checkpoint={transdiff.best}", "--priors-checkpoint={priors.best}",
           "--regression-checkpoint={regression.best}", "--data=${data_root}", --repeats=3, --threads=2, --sizes=320x240,
           "--runs", "{eval-raw.dir}", "{eval-cleargrasp.dir}", "{eval-cleargrasp_oracle.dir}", "{regression.dir}",
           "{transdiff.dir}", "{transdiff-k2.dir}", "{transdiff-only_rgb.dir}", "--sweep={steps.dir}",
           "--grasp=${out_dir}/grasp"]
    after: [grasp]   # when it runs (--with grasp), so that the bench's grasp section has the whole table
  grasp:
    # the 120-scene grasp table, 2-3 hours on 2 cores (25-50 core-seconds a scene and method): make cpu-grasp (python -m transdiff.stages cpu --with grasp)
    command: grasp
    optional: true
    cores: 2
    multirun: true
    args: ["method=ground_truth,raw,regression,cleargrasp,transdiff", "checkpoints.priors={priors.best}",
           "sources.regression.checkpoint={regression.best}", "sources.transdiff.checkpoint={transdiff.best}"]
