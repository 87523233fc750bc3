# Stable Diffusion's VAE (or any diffusers AutoencoderKL) from a local folder, frozen; latents at H/8 x W/8.
#   model/codec=diffusers_vae model.codec.path=/path/to/stable-diffusion/vae model.autoencoder_checkpoint=null
_target_: transdiff.models.autoencoder.DiffusersVAE
path: ???
subfolder: null
max_depth: 3.0
