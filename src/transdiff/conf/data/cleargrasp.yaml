# ClearGrasp (download it, then data.root=<dir holding cleargrasp-dataset-train / cleargrasp-dataset-test-val>).
# Splits from folder names: real-val/*, real-test/*, <object>-train/-val/-test. A root without test sets is tested
# on its validation sets (with a warning). ClearGrasp's own script evaluates at 256x144: data.image_size=[144,256].
defaults:
  - common/image_size@_here_
  - _self_
_target_: transdiff.data.datamodule.DepthDataModule
root: ${paths.data_dir}/cleargrasp
batch_size: 8
eval_batch_size: 8
num_workers: 2
pin_memory: false
dataset:
  _target_: transdiff.data.cleargrasp.ClearGrasp
  _partial_: true
  # fnmatch patterns on subset paths, e.g. ["*real-test/d435"]; null = all
  subsets: null
augment:
  _target_: transdiff.data.augment.BatchAugmentation
  flip_probability: 0.5
  color_probability: 0.8
  # [H, W]: train on windows around the glass (a step costs a fraction of a whole frame's); null: whole frames
  crop_size: null
prepare: null
# a transdiff-refine folder: adds each sample's initially refined depth (the diffusion stage reads it)
refined_cache: null
# more transdiff-refine folders of the train frames, made by other priors: a train frame's condition is drawn from
# these and refined_cache's (the denoiser sees each frame with several priors' errors); val and test keep refined_cache
train_refined_caches: []
# part of the train split only: N, its first N frames (a learning curve against the amount of data); [start, stop],
# those frames (make cpu: the denoiser on frames the priors never saw); null: all
train_frames: null
