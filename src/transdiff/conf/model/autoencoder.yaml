# The depth autoencoder whose frozen latent space the diffusion stage works in (train: experiment=autoencoder).
# Its validation/test metrics are those of the reconstruction of the ground truth: the floor of TransDiff's error.
defaults:
  - codec: small
  - _self_
_target_: transdiff.models.autoencoder.DepthAutoencoderModel
gradient_weight: 1.0
# running estimate of 1 / std of the latents (kept in the checkpoint): scales latents to unit variance
scale_momentum: 0.01
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 3.0e-4
  weight_decay: 0.0
scheduler: null
