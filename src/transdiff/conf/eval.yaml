# transdiff-eval: test a checkpoint, or a baseline that needs none, on the test split; write <run>/metrics.json.
# Example: transdiff-eval model=raw data=cleargrasp data.root=/path/to/cleargrasp save_predictions=true
#          transdiff-eval ckpt_path=outputs/train/runs/<stamp>/checkpoints/last.ckpt data=transcg
#          transdiff-eval weights=weights/cpu data=synthetic data.root=data/synthetic-cpu   # the shipped TransDiff
defaults:
  - _self_
  - data: cleargrasp
  - model: raw
  - trainer: cpu
  - callbacks: eval
  - logger: none
  - checkpoints: default
  - paths: default
  - hydra: default
  - experiment: null
  - debug: null

task_name: eval
seed: 42
# a checkpoint written by transdiff-train; its stored config rebuilds the model (the model group is then unused)
ckpt_path: null
# or a weights folder (transdiff-export; weights/cpu is the shipped one): its transdiff part with its priors, or with
# checkpoints.priors where that is set (a priors run tried with the published diffusion)
weights: null
# keys merged into the checkpoint's stored model config before it is built (needs ckpt_path or weights; a key the stored
# config lacks is an error), e.g. ++model_overrides.num_inference_steps=5 evaluates a diffusion model with fewer DDIM
# steps than it was trained with. metrics.json's model_config holds the config that was evaluated.
model_overrides: {}
# a TransDiff model (ckpt_path or weights) is tested through transdiff.pipeline.TransDiffPipeline with these
# PipelineSettings fields in place of the weights' recommended ones (or a checkpoint's defaults), e.g.
# ++pipeline.glass_median_px=0; metrics.json records the settings that ran
pipeline: {}
# write <run>/predictions/<sample>.npy (float32 metres) and predictions/index.csv
save_predictions: false
