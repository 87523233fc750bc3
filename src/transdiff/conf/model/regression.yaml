# Direct regression baseline: a UNet from RGB + raw depth (+ its validity) to depth.
_target_: transdiff.models.regression.DepthRegression
max_depth: 3.0
# what the net corrects: raw (the sensor's depth, holes pre-filled) or refined (the initially refined depth of
# data.refined_cache, then also an input: set net.in_channels=6), the plain network beside TransDiff's diffusion
base: raw
net:
  _target_: transdiff.models.unet.UNet
  in_channels: 5
  out_channels: 1
  widths: [32, 64, 128, 256]
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 1.0e-3
  weight_decay: 1.0e-4
scheduler: null
loss:
  _target_: transdiff.models.losses.MaskedL1GradientLoss
  transparent_weight: 5.0
  gradient_weight: 0.5
  # metres per metre: each glass's mean signed error, counted once per glass (the batch's glass_ids); 0 = off
  glass_offset_weight: 0.0
