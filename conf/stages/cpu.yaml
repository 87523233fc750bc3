# make cpu: the whole cpu profile (python -m transdiff.stages cpu), each stage a folder of out_dir; a rerun skips
# what is done (<stage>/stage.json) and continues an interrupted stage. {stage.best}: that stage's best checkpoint;
# {stage.dir}: its folder. Overrides: make cpu ARGS='train_args=[trainer=gpu] stages.priors.args=[...]'.
out_dir: outputs/cpu
data_root: data/synthetic-cpu
# cores of this machine the stages share; a stage with `cores: N` gets N torch threads
cores: 2
# added to every training stage (e.g. [trainer=gpu] or [trainer.max_time=null]); min_epochs=0 lets max_time stop
# a training inside its first epoch (Lightning trains min_epochs whatever the time)
train_args: [logger=csv, data.num_workers=1, trainer.min_epochs=0]
stages:
  data:
    command: generate
    args: [profile=cpu, "out_dir=${data_root}"]
    cores: 2
  priors:
    command: train
    # [16..128]: 4x cheaper than the default [32..256], which learnt no mask in one 22-min epoch on one core;
    # the raw depth as input too: its holes and see-through depth on glass tell the mask. 70 min on one core
    # (456 steps): the priors are what the refined depth's glass error depends on most; after 18 min (129 steps)
    # ClearGrasp's median glass error was 1.05 cm (mask IoU 0.69), after 70 min 0.77 cm (mask IoU 0.95)
    args: [experiment=priors, data=synthetic, "data.root=${data_root}", "model.net.widths=[16,32,64,128]",
           model.use_raw_depth=true,
           trainer.max_epochs=40, "trainer.max_time=00:01:10:00"]
    after: [data]
  autoencoder:
    command: train
    args: [experiment=autoencoder, data=synthetic, "data.root=${data_root}", trainer.max_epochs=3,
           "trainer.max_time=00:00:05:00"]
    after: [data]
  refine:
    command: refine
    args: [data=synthetic, "data.root=${data_root}", "checkpoints.priors={priors.best}", "out_dir={refine.dir}/cache"]
  transdiff:
    command: train
    args: &transdiff [experiment=transdiff, data=synthetic, "data.root=${data_root}",
           "checkpoints.priors={priors.best}", "checkpoints.autoencoder={autoencoder.best}",
           "data.refined_cache={refine.dir}/cache", model.num_inference_steps=5, trainer.max_epochs=40,
           "trainer.max_time=00:00:20:00"]
  # the ablations: the same, with the change named last (the last value of a Hydra override wins)
  transdiff-k2:
    command: train
    args: [*transdiff, model.training_mode=target_steps, model.target_steps=2, model.num_inference_steps=2,
           "trainer.max_time=00:00:10:00"]
  transdiff-only_rgb:
    command: train
    args: [*transdiff, model.conditioning=only_rgb, "trainer.max_time=00:00:10:00"]
  regression:
    command: train
    args: [model=regression, data=synthetic, "data.root=${data_root}", trainer.max_epochs=40,
           "trainer.max_time=00:00:08:00"]
    after: [data]
  eval-raw:
    command: eval
    args: [model=raw, data=synthetic, "data.root=${data_root}"]
    after: [data]
  eval-cleargrasp:
    command: eval
    args: [model=cleargrasp, data=synthetic, "data.root=${data_root}", "checkpoints.priors={priors.best}"]
  eval-cleargrasp_oracle:
    command: eval
    args: [model=cleargrasp_oracle, data=synthetic, "data.root=${data_root}"]
    after: [data]
  steps:
    # paper table III, upper half: the transdiff checkpoint with 20..2 DDIM steps, one chain
    command: eval
    multirun: true
    args: ["ckpt_path={transdiff.best}", data=synthetic, "data.root=${data_root}",
           "data.refined_cache={refine.dir}/cache", "++model_overrides.num_inference_steps=20,10,5,2",
           ++model_overrides.num_samples=1]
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
