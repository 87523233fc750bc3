# The depth autoencoder trained by `experiment=autoencoder` (its weights come from model.autoencoder_checkpoint).
_target_: transdiff.models.autoencoder.SmallDepthAutoencoder
# one stride-2 level per width after the first: [16, 32, 64] gives latents at H/4 x W/4
widths: [16, 32, 64]
latent_channels: 8
max_depth: 3.0
