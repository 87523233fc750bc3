# A plan in miniature on the toy set, for tests: python -m transdiff.stages toy out_dir=/tmp/plan data_root=<toy set>
out_dir: outputs/toy-plan
data_root: data/toy-cleargrasp
cores: 2
train_args: [logger=csv]
data: [data=cleargrasp, "data.root=${data_root}", "data.image_size=[64,80]", data.batch_size=4, data.num_workers=0]
stages:
  regression:
    command: train
    args: [model=regression, "model.net.widths=[8,16]", "${data}", trainer.max_epochs=4, test=false]
  eval-raw:
    command: eval
    args: [model=raw, "${data}"]
  eval-regression:
    command: eval
    args: ["ckpt_path={regression.best}", "${data}"]
