# Our synthetic set (make data): splits train, val, and test = test-known + test-novel (reported per subset).
defaults:
  - common/image_size@_here_
  - _self_
_target_: transdiff.data.datamodule.DepthDataModule
root: ${paths.data_dir}/synthetic-cpu
batch_size: 8
eval_batch_size: 8
num_workers: 2
pin_memory: false
dataset:
  _target_: transdiff.data.synthetic.SyntheticGlass
  _partial_: true
augment:
  _target_: transdiff.data.augment.BatchAugmentation
  flip_probability: 0.5
  color_probability: 0.8
  # [H, W]: train on windows around the glass (a step costs a fraction of a whole frame's); null: whole frames
  crop_size: null
  # metres: the refined depth of each glass moved by its own N(0, std) offset in training (the denoiser's
  # condition; 0 = as the cache has it), faded over glass_offset_fade_px at the outline
  glass_offset_std: 0.0
  glass_offset_fade_px: 3.0
prepare: null
# a transdiff-refine folder: adds each sample's initially refined depth (the diffusion stage reads it)
refined_cache: null
# more transdiff-refine folders of the train frames, made by other priors: a train frame's condition is drawn from
# these and refined_cache's (the denoiser sees each frame with several priors' errors); val and test keep refined_cache
train_refined_caches: []
# part of the train split only: N, its first N frames (a learning curve against the amount of data); [start, stop],
# those frames (make cpu: the denoiser on frames the priors never saw); null: all
train_frames: null
