"""The depth latent space of the diffusion stage: a frozen encoder from depth to latents, and back.

As in the paper, depth enters an image autoencoder as a 3-channel image: ``image = 2 * clamp(depth / max_depth,
0, 1) - 1`` in every channel (so [0, max_depth] metres maps to [-1, 1], Stable Diffusion's input range), and the
three decoded channels are averaged. Latents are multiplied by ``latent_scale`` so that they have about unit
standard deviation, the scale the noise schedule assumes (Stable Diffusion's VAE: 0.18215).

Two codecs share that interface: :class:`SmallDepthAutoencoder`, trained here by the ``autoencoder`` stage (an
SD-size VAE costs ~0.3 TFLOP per 320x240 frame on a CPU), and :class:`DiffusersVAE`, which wraps
``diffusers.AutoencoderKL.from_pretrained(<local dir>)`` for users who have Stable Diffusion's VAE weights.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from transdiff.models.base import DepthCompletionModel
from transdiff.models.losses import MaskedL1GradientLoss
from transdiff.models.unet import Float32, conv_block


def depth_to_image(depth: torch.Tensor, max_depth: float) -> torch.Tensor:
    """(B, 1, H, W) metres -> (B, 3, H, W) in [-1, 1]; missing depth (0) maps to -1."""
    return (2.0 * (depth / max_depth).clamp(0.0, 1.0) - 1.0).expand(-1, 3, -1, -1)


def image_to_depth(image: torch.Tensor, max_depth: float) -> torch.Tensor:
    """The inverse of :func:`depth_to_image`, averaging the three channels: (B, 1, H, W) metres."""
    return ((image.mean(dim=1, keepdim=True) + 1.0) / 2.0).clamp(0.0, 1.0) * max_depth


class DepthCodec(nn.Module):
    """``encode`` depth (metres) to scaled latents (B, C, H/f, W/f) and ``decode`` them back to metres."""

    latent_channels: int
    downsample: int
    max_depth: float

    def encode(self, depth: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError


class SmallDepthAutoencoder(DepthCodec):
    """A convolutional autoencoder with ``len(widths) - 1`` stride-2 levels (``downsample = 2**levels``).

    Each direction has a fixed path beside its CNN: latent channel 0 gets the depth image's f x f patch means,
    and the decoder's output gets channel 0 upsampled bilinearly. The CNNs' GroupNorms drop each image's mean
    (its absolute depth), and the fixed paths carry it and the smooth part of the surface; both CNNs' last layers
    start at zero, so training starts from a blurred but metrically right reconstruction and learns the detail
    (edges) on top. ``latent_scale`` is a buffer: the autoencoder stage keeps it at 1 / (running std of the
    latents), so a checkpoint carries it.
    """

    def __init__(
        self, widths: Sequence[int] = (16, 32, 64), latent_channels: int = 4, max_depth: float = 3.0
    ):
        super().__init__()
        widths = list(widths)
        if len(widths) < 2:
            raise ValueError("autoencoder widths need at least two levels (one downsampling)")
        self.latent_channels = latent_channels
        self.downsample = 2 ** (len(widths) - 1)
        self.max_depth = max_depth
        layers: list[nn.Module] = [conv_block(3, widths[0])]
        for previous, width in zip(widths, widths[1:], strict=False):
            layers += [nn.Conv2d(previous, width, 3, stride=2, padding=1), conv_block(width, width)]
        layers.append(Float32(nn.Conv2d(widths[-1], latent_channels, 1)))
        self.encoder = nn.Sequential(*layers)
        layers = [nn.Conv2d(latent_channels, widths[-1], 3, padding=1), conv_block(widths[-1], widths[-1])]
        for previous, width in zip(widths[::-1], widths[::-1][1:], strict=False):
            layers += [nn.Upsample(scale_factor=2, mode="nearest"), conv_block(previous, width)]
        layers.append(Float32(nn.Conv2d(widths[0], 3, 3, padding=1)))
        self.decoder = nn.Sequential(*layers)
        for last in (self.encoder[-1].module, self.decoder[-1].module):
            nn.init.zeros_(last.weight)
            nn.init.zeros_(last.bias)
        self.register_buffer("latent_scale", torch.tensor(1.0))

    def _check_size(self, depth: torch.Tensor) -> None:
        if depth.shape[-2] % self.downsample or depth.shape[-1] % self.downsample:
            raise ValueError(
                f"depth of size {tuple(depth.shape[-2:])} is not divisible by the autoencoder's downsampling "
                f"{self.downsample}; choose data.image_size as multiples of it (e.g. [240, 320])"
            )

    def encode_unscaled(self, depth: torch.Tensor) -> torch.Tensor:
        self._check_size(depth)
        image = depth_to_image(depth, self.max_depth)
        latent = self.encoder(image).float()
        means = F.avg_pool2d(image[:, :1].float(), self.downsample)
        return torch.cat([latent[:, :1] + means, latent[:, 1:]], dim=1)

    def encode(self, depth: torch.Tensor) -> torch.Tensor:
        return self.encode_unscaled(depth) * self.latent_scale

    def decode_image(self, unscaled: torch.Tensor) -> torch.Tensor:
        """Unscaled latents -> the 3-channel depth image (about [-1, 1]; :func:`image_to_depth` clamps)."""
        smooth = F.interpolate(
            unscaled[:, :1].float(), scale_factor=self.downsample, mode="bilinear", align_corners=False
        )
        return self.decoder(unscaled).float() + smooth

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        return image_to_depth(self.decode_image(latent / self.latent_scale), self.max_depth)


class DiffusersVAE(DepthCodec):
    """Stable Diffusion's (or any ``AutoencoderKL``'s) VAE from a local folder, frozen; latents are the mean of
    the posterior times the VAE's ``scaling_factor``."""

    def __init__(self, path: str, max_depth: float = 3.0, subfolder: str | None = None):
        super().__init__()
        from diffusers import AutoencoderKL

        folder = Path(path).expanduser()
        if not folder.is_dir():
            raise FileNotFoundError(
                f"{folder}: no AutoencoderKL folder there (it holds config.json and the weights, e.g. the "
                "'vae' folder of a Stable Diffusion checkpoint)"
            )
        self.vae = (
            AutoencoderKL.from_pretrained(str(folder), subfolder=subfolder).requires_grad_(False).eval()
        )
        self.latent_channels = self.vae.config.latent_channels
        self.downsample = 2 ** (len(self.vae.config.block_out_channels) - 1)
        self.max_depth = max_depth
        self.scaling_factor = float(self.vae.config.scaling_factor)

    def encode(self, depth: torch.Tensor) -> torch.Tensor:
        image = depth_to_image(depth, self.max_depth)
        return self.vae.encode(image).latent_dist.mean * self.scaling_factor

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        return image_to_depth(self.vae.decode(latent / self.scaling_factor).sample, self.max_depth)


class DepthAutoencoderModel(DepthCompletionModel):
    """The ``autoencoder`` stage: learns to reconstruct ground-truth depth through the latent bottleneck.

    Its "prediction" is the reconstruction of the ground truth, so its validation and test metrics say how much
    depth accuracy the latent space itself loses: the floor of the diffusion stage's error.
    """

    stage = "autoencoder"

    def __init__(
        self,
        codec: SmallDepthAutoencoder,
        optimizer: Callable[..., torch.optim.Optimizer],
        scheduler: Callable[..., torch.optim.lr_scheduler.LRScheduler] | None = None,
        gradient_weight: float = 1.0,
        scale_momentum: float = 0.01,
    ):
        super().__init__(optimizer, scheduler)
        self.codec = codec
        self.depth_loss = MaskedL1GradientLoss(transparent_weight=1.0, gradient_weight=gradient_weight)
        self.scale_momentum = scale_momentum

    def predict_depth(self, batch: dict) -> torch.Tensor:
        return self.codec.decode(self.codec.encode(batch["gt_depth"]))

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        gt = batch["gt_depth"]
        latent = self.codec.encode_unscaled(gt)
        with torch.no_grad():
            std = latent.float().std().clamp(min=1e-6)
            scale = self.codec.latent_scale
            scale.lerp_(1.0 / std, 1.0 if self.global_step == 0 else self.scale_momentum)
        image = self.codec.decode_image(latent)
        depth = image_to_depth(image, self.codec.max_depth)
        # the image loss also covers pixels without ground truth (-1): decoded holes stay holes
        image_loss = F.l1_loss(image, depth_to_image(gt, self.codec.max_depth))
        depth_loss = self.depth_loss(depth, gt, batch["mask"])
        loss = image_loss + depth_loss["loss"]
        self.log_dict(
            {"train/loss": loss, "train/depth_l1": depth_loss["l1"], "train/latent_std": std},
            prog_bar=True,
            batch_size=gt.shape[0],
        )
        return loss
