# TransDiff: latent diffusion (RVCDB denoiser) conditioned on RGB and the initially refined depth.
#   1. transdiff-train experiment=autoencoder                    -> the frozen depth codec
#   2. transdiff-refine checkpoints.priors=<priors ckpt>         -> <data.root>/refined (the refined depth)
#   3. transdiff-train experiment=transdiff checkpoints.autoencoder=<ae ckpt> checkpoints.priors=<priors ckpt>
defaults:
  - codec: small
  - cleargrasp@refiner
  - _self_
_target_: transdiff.models.transdiff.TransDiff
# refined: RGB + initially refined depth (the paper's RVCDB); only_rgb: RGB alone (the paper's ablation)
conditioning: refined
autoencoder_checkpoint: ${checkpoints.autoencoder}
diffusion:
  _target_: transdiff.models.diffusion.DiffusionConfig
  num_train_timesteps: 1000
  beta_schedule: scaled_linear
  beta_start: 0.00085
  beta_end: 0.012
  # epsilon | sample | v_prediction (v pairs with rescale_betas_zero_snr)
  prediction_type: sample
  timestep_spacing: trailing
  rescale_betas_zero_snr: false
# standard: random t, one denoising step; target_steps: the K-step DDIM chain inside the training step
training_mode: standard
target_steps: null
# DDIM steps (eta = 0) at validation and test; the paper tables' headline setting (transdiff.report reads it)
num_inference_steps: 20
# chains per test frame: their median is the depth, their median absolute deviation the uncertainty
num_samples: 5
sampling_seed: 0
# the refined depth's uncertainty (the global optimization's looseness and the mask's doubt) as a further input of
# the condition and the decoder: where the refined depth is likely wrong, i.e. where to correct it
uncertainty_input: false
# the sensor's raw depth and its validity as a further input of the condition: what the sensor saw on the glass
# (holes, background, surface hits) says more of how wrong the refined depth is there than the refined depth does
raw_depth_input: false
# what the chain denoises: depth (the latent of the depth, the paper's) or correction (the latent correction of the
# refined depth on the glass, through the frozen codec; needs decoder: null): a chain that outputs zero returns the
# refined depth, so the denoiser learns only where and how its condition is wrong
latent_target: depth
# correction latents x this: about unit spread on the glass, the scale the noise schedule assumes (the published
# codec's E(gt) - E(refined) on the val glass: std 0.13)
correction_scale: 8.0
ddim_weight: 1.0
pixel_weight: 1.0
latent_weight: 1.0
# mean |error| (m) on the transparent pixels of the decoded depths: what a grasp needs, which L_pixel (scale-
# invariant, over the whole frame) weighs little
glass_weight: 2.0
# each glass's mean signed error (m) of the decoded depths, counted once per glass: the placement of every glass,
# which the per-pixel terms let the network trade for one shift of all (transdiff.models.losses.glass_offset_error)
glass_offset_weight: 0.0
pixel_loss:
  _target_: transdiff.models.losses.ScaleInvariantLoss
  # Eigen's scale-invariant loss on log depth: sqrt(mean(d^2) + sign * lambda_ * mean(d)^2). The paper prints
  # sign +1; Eigen, DiffusionDepth and DDP use -1 (see transdiff.models.losses.ScaleInvariantLoss)
  lambda_: 0.85
  sign: -1.0
  log_depth: true
condition:
  _target_: transdiff.models.rvcdb.VisualCondition
  _partial_: true
  channels: 64
  widths: [16, 32, 64, 128]
denoiser:
  _target_: transdiff.models.rvcdb.RVCDB
  _partial_: true
  channels: 128
  num_blocks: 4
  attention_heads: 4
  attention_downsample: 2
# the depth decoder: GuidedDepthDecoder (resize-convolutions from the latent, full-resolution RGB and refined-depth
# features, a bounded correction of the refined depth) or LightDepthDecoder (the paper's: 1x1 conv, 3x3 transposed
# convs, sigmoid; a period-4 grid); null decodes with the frozen codec
decoder:
  _target_: transdiff.models.rvcdb.GuidedDepthDecoder
  _partial_: true
  # it runs at full resolution: 16 channels cost ~0.2 GFLOP per 320x240 frame
  channels: 16
  max_residual: 0.5
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 5.0e-4
  weight_decay: 1.0e-4
scheduler: null
