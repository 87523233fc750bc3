# make results (python -m transdiff.stages results): the published weights (weights/cpu) measured on the cpu set's
# test splits, every method on the same frames: the README's result tables, in outputs/results/REPORT.md with the
# commit that made them. 6 min on 2 cores once the set exists, 25 min from nothing (its data stage: 19 min).
# make cpu trains models of its own; this plan trains nothing. The bench's steps sweep and grasp table are left out
# (no such stages here) unless `--with grasp` adds the grasp table.
out_dir: outputs/results
data_root: data/synthetic-cpu
weights: weights/cpu
# the full-precision checkpoint the published priors were exported from (weights/candidates/README.md): ClearGrasp
# loads its priors from a checkpoint
priors: weights/candidates/priors-lite0-dice-seed7-462.ckpt
# the public-format fixture frames beside the checkout: eval-fixtures-transdiff runs when the folder is there
fixtures: ${oc.env:TRANSDIFF_FIXTURES,../shared/fixtures}/cleargrasp
cores: 2
train_args: []
stages:
  data:
    command: generate
    # the set's val and test scenes only (this plan trains nothing): 300 of its 1000 scenes; make data adds the rest
    args: [profile=cpu, "out_dir=${data_root}", train_scenes=0]
    cores: 2
  eval-raw:
    command: eval
    args: [model=raw, data=synthetic, "data.root=${data_root}"]
    after: [data]
  eval-cleargrasp:
    command: eval
    args: [model=cleargrasp, data=synthetic, "data.root=${data_root}", "checkpoints.priors=${priors}"]
    after: [data]
  eval-cleargrasp_oracle:
    command: eval
    args: [model=cleargrasp_oracle, data=synthetic, "data.root=${data_root}"]
    after: [data]
  eval-transdiff:
    # exactly what transdiff-infer runs with no flags: the folder's own priors and its recommended pipeline
    # settings (weights.json `pipeline`), the global optimization per frame
    command: eval
    args: ["weights=${weights}", data=synthetic, "data.root=${data_root}"]
    after: [data]
  eval-fixtures-transdiff:
    # the same on frames nobody here rendered (a real D435 frame and a ClearGrasp Blender render)
    command: eval
    requires: ${fixtures}
    args: ["weights=${weights}", data=cleargrasp, "data.root=${fixtures}"]
  bench:
    command: bench
    cores: 2
    args: ["--weights=${weights}", "--data=${data_root}", --repeats=3, --threads=2, --sizes=320x240,
           "--runs", "{eval-raw.dir}", "{eval-cleargrasp.dir}", "{eval-cleargrasp_oracle.dir}", "{eval-transdiff.dir}",
           "--sweep=${out_dir}/steps", "--grasp=${out_dir}/grasp"]
    after: [grasp]   # when it runs (--with grasp), so that the bench's grasp section has the whole table
  grasp:
    # the 120-scene grasp table of the published weights, 4-5 hours on 2 cores: make results-grasp
    command: grasp
    optional: true
    cores: 2
    multirun: true
    args: ["method=ground_truth,raw,cleargrasp,transdiff", "checkpoints.priors=${priors}", benchmark.render_rgb=true]
