"""The Refined Visual Conditioned Denoising Block (paper section III-C) and the depth decoders.

:class:`VisualCondition` runs once per frame: multi-scale features of the RGB image and (``refined``
conditioning) of the initially refined depth, aggregated at H/4 x W/4 and brought to the latent resolution by
a local (3x3) projection. :class:`RVCDB` runs at every denoising step: the noisy depth latent fused with that
condition, self-attention over the fused features, then bottleneck CNN blocks with channel-wise attention and
residual connections, modulated by the timestep embedding (diffusers' sinusoidal ``Timesteps``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from diffusers.models.embeddings import TimestepEmbedding, Timesteps
from torch import nn

from transdiff.models.base import network_input
from transdiff.models.unet import Float32

#: Metres at which :func:`uncertainty_channel` reaches one half: the refined depth's uncertainty on a glass it
#: holds is a few millimetres, on one it does not tens of centimetres.
UNCERTAINTY_SCALE = 0.05


def uncertainty_channel(uncertainty: torch.Tensor) -> torch.Tensor:
    """The refined depth's uncertainty (B, 1, H, W) metres as a network input in [0, 1): u / (u + 5 cm)."""
    return uncertainty / (uncertainty + UNCERTAINTY_SCALE)


def depth_guide(
    rgb: torch.Tensor,
    depth: torch.Tensor | None,
    uncertainty: torch.Tensor | None,
    max_depth: float,
    uses_uncertainty: bool,
) -> torch.Tensor:
    """:func:`network_input` of the frame, and the :func:`uncertainty_channel` for a network that takes it."""
    x = network_input(rgb, depth, max_depth)
    if not uses_uncertainty:
        return x
    if uncertainty is None:
        raise ValueError(
            "transdiff: model.uncertainty_input needs the refined depth's uncertainty: a refined-depth cache "
            "built with it, or a refiner with uncertainty_modes > 0"
        )
    return torch.cat([x, uncertainty_channel(uncertainty).to(x.dtype)], dim=1)


def norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(math.gcd(8, channels), channels)


def resize_to(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Area-average when shrinking (keeps every pixel's contribution), bilinear when enlarging."""
    if tuple(x.shape[-2:]) == tuple(size):
        return x
    if x.shape[-2] >= size[0] and x.shape[-1] >= size[1]:
        return F.adaptive_avg_pool2d(x, size)
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


class MultiScaleEncoder(nn.Module):
    """A strided CNN over one input; its features at strides 2, 4, 8, ... are each projected to ``out_channels``
    and summed at H/4 x W/4: local detail from the fine levels, context from the coarse ones. The input itself,
    area-averaged to H/4, is one more level: the CNN's GroupNorms drop each image's mean, i.e. absolute depth."""

    def __init__(self, in_channels: int, widths: Sequence[int], out_channels: int):
        super().__init__()
        self.stages = nn.ModuleList()
        previous = in_channels
        for width in widths:
            self.stages.append(
                nn.Sequential(
                    nn.Conv2d(previous, width, 3, stride=2, padding=1, bias=False),
                    norm(width),
                    nn.SiLU(),
                    nn.Conv2d(width, width, 3, padding=1, bias=False),
                    norm(width),
                    nn.SiLU(),
                )
            )
            previous = width
        self.projections = nn.ModuleList(nn.Conv2d(width, out_channels, 1) for width in widths)
        self.input_projection = Float32(nn.Conv2d(in_channels, out_channels, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = (math.ceil(x.shape[-2] / 4), math.ceil(x.shape[-1] / 4))
        fused = self.input_projection(resize_to(x.float(), size))
        for stage, projection in zip(self.stages, self.projections, strict=True):
            x = stage(x)
            fused = fused + resize_to(projection(x), size)
        return fused


class VisualCondition(nn.Module):
    """The fused visual condition ``c`` at the latent resolution, from RGB and (optionally) the refined depth,
    with ``uses_uncertainty`` its uncertainty (where the refined depth is likely wrong) and with
    ``uses_raw_depth`` the sensor's raw depth and its validity (what the sensor saw on the glass: the strongest
    per-glass cue of how wrong the refined depth is there)."""

    def __init__(
        self,
        channels: int = 64,
        widths: Sequence[int] = (16, 32, 64, 128),
        use_refined_depth: bool = True,
        max_depth: float = 3.0,
        uses_uncertainty: bool = False,
        uses_raw_depth: bool = False,
    ):
        super().__init__()
        self.channels = channels
        self.max_depth = max_depth
        self.uses_uncertainty = uses_uncertainty and use_refined_depth
        self.uses_raw_depth = uses_raw_depth and use_refined_depth
        self.rgb = MultiScaleEncoder(3, widths, channels)
        depth_channels = 2 + self.uses_uncertainty + 2 * self.uses_raw_depth
        self.depth = MultiScaleEncoder(depth_channels, widths, channels) if use_refined_depth else None
        self.projection = nn.Sequential(
            norm(channels), nn.SiLU(), nn.Conv2d(channels, channels, 3, padding=1)
        )

    @property
    def use_refined_depth(self) -> bool:
        return self.depth is not None

    def forward(
        self,
        rgb: torch.Tensor,
        refined_depth: torch.Tensor | None,
        latent_size: tuple[int, int],
        refined_uncertainty: torch.Tensor | None = None,
        raw_depth: torch.Tensor | None = None,
    ) -> torch.Tensor:
        if not self.use_refined_depth:
            refined_depth = None
        x = depth_guide(rgb, refined_depth, refined_uncertainty, self.max_depth, self.uses_uncertainty)
        fused = self.rgb(x[:, :3])
        if self.depth is not None:
            if refined_depth is None:
                raise ValueError("refined conditioning needs the initially refined depth")
            depth = x[:, 3:]
            if self.uses_raw_depth:
                if raw_depth is None:
                    raise ValueError("transdiff: model.raw_depth_input needs the frame's raw_depth")
                depth = torch.cat([depth, network_input(rgb, raw_depth, self.max_depth)[:, 3:]], dim=1)
            fused = fused + self.depth(depth)
        return self.projection(resize_to(fused, latent_size))


class ChannelAttention(nn.Module):
    """Squeeze-and-excitation: reweights channels by a gate computed from their global averages."""

    def __init__(self, channels: int, reduction: int = 4):
        super().__init__()
        hidden = max(channels // reduction, 4)
        self.gate = nn.Sequential(
            nn.Linear(channels, hidden), nn.SiLU(), nn.Linear(hidden, channels), nn.Sigmoid()
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gate(x.mean(dim=(-2, -1))).to(x.dtype)[..., None, None]


class BottleneckBlock(nn.Module):
    """1x1 reduce, 3x3, 1x1 expand (ResNet's bottleneck), timestep scale/shift, channel attention, residual."""

    def __init__(self, channels: int, time_channels: int, reduction: int = 2):
        super().__init__()
        mid = max(channels // reduction, 8)
        self.reduce = nn.Sequential(norm(channels), nn.SiLU(), nn.Conv2d(channels, mid, 1))
        self.time = nn.Linear(time_channels, 2 * mid)
        self.spatial = nn.Sequential(norm(mid), nn.SiLU(), nn.Conv2d(mid, mid, 3, padding=1))
        self.expand = nn.Sequential(norm(mid), nn.SiLU(), nn.Conv2d(mid, channels, 1))
        self.attention = ChannelAttention(channels)

    def forward(self, x: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
        h = self.reduce(x)
        scale, shift = self.time(time).to(h.dtype)[..., None, None].chunk(2, dim=1)
        h = self.expand(self.spatial(h * (1 + scale) + shift))
        return x + self.attention(h)


class SelfAttention(nn.Module):
    """Multi-head self-attention over the feature map, pooled by ``downsample`` first (4800 tokens at 80x60
    cost more than the rest of a step on a CPU), added back upsampled."""

    def __init__(self, channels: int, heads: int = 4, downsample: int = 2):
        super().__init__()
        self.norm = norm(channels)
        self.attention = nn.MultiheadAttention(channels, heads, batch_first=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        h = self.norm(x)
        if self.downsample > 1:
            h = F.avg_pool2d(h, self.downsample, ceil_mode=True)
        b, c, height, width = h.shape
        heads = self.attention.num_heads
        tokens = h.flatten(2).transpose(1, 2)
        # the module's projections around torch's fused attention kernel: on a CPU twice as fast as the
        # module's own forward (the same result), which a denoiser step spends a third of its time in
        qkv = F.linear(tokens, self.attention.in_proj_weight, self.attention.in_proj_bias)
        query, key, value = qkv.unflatten(-1, (3, heads, c // heads)).permute(2, 0, 3, 1, 4)
        attended = F.scaled_dot_product_attention(query, key, value).transpose(1, 2).flatten(2)
        attended = self.attention.out_proj(attended).transpose(1, 2).reshape(b, c, height, width)
        return x + resize_to(attended, size)


class RVCDB(nn.Module):
    """mu_theta(x_t, t, c): the denoising network, at the latent resolution."""

    def __init__(
        self,
        latent_channels: int = 4,
        condition_channels: int = 64,
        channels: int = 128,
        num_blocks: int = 4,
        attention_heads: int = 4,
        attention_downsample: int = 2,
    ):
        super().__init__()
        time_channels = 4 * channels
        self.time_projection = Timesteps(channels, flip_sin_to_cos=True, downscale_freq_shift=0)
        self.time_embedding = TimestepEmbedding(channels, time_channels)
        self.fuse = nn.Conv2d(latent_channels + condition_channels, channels, 3, padding=1)
        self.attention = SelfAttention(channels, attention_heads, attention_downsample)
        self.blocks = nn.ModuleList(BottleneckBlock(channels, time_channels) for _ in range(num_blocks))
        self.out = nn.Sequential(
            norm(channels), nn.SiLU(), Float32(nn.Conv2d(channels, latent_channels, 3, padding=1))
        )

    def forward(self, noisy: torch.Tensor, timesteps: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        return self.denoise(noisy, timesteps, self.condition_features(condition))

    def condition_features(self, condition: torch.Tensor) -> torch.Tensor:
        """The fusing convolution's share of the condition: the same at every step of every chain of a frame, so
        the sampler computes it once (it is 16 of the fuse's 17 parts, a fifth of a step)."""
        weight = self.fuse.weight[:, self.fuse.in_channels - condition.shape[1] :]
        return F.conv2d(condition.to(weight.dtype), weight, padding=self.fuse.padding)

    def denoise(self, noisy: torch.Tensor, timesteps: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """The network on ``noisy`` given :meth:`condition_features` of its condition: one per frame, the
        samples of a frame's chains consecutive in ``noisy``."""
        time = self.time_embedding(self.time_projection(timesteps).to(noisy.dtype))
        weight = self.fuse.weight[:, : noisy.shape[1]]
        fused = F.conv2d(
            noisy, weight.to(noisy.dtype), self.fuse.bias.to(noisy.dtype), padding=self.fuse.padding
        )
        h = self.attention(add_per_frame(fused, features.to(fused.dtype)))
        for block in self.blocks:
            h = block(h, time)
        return self.out(h)


def doublings(downsample: int) -> int:
    """How many factor-2 upsamplings bring a latent back to full resolution."""
    if downsample < 1 or downsample & (downsample - 1):
        raise ValueError(f"latent downsampling must be a power of 2, got {downsample}")
    return int(math.log2(downsample))


class LightDepthDecoder(nn.Module):
    """Final latent -> depth: a 1x1 conv, one 3x3 transposed conv (stride 2) per factor 2 of the latent's
    downsampling (the paper's single one is for its H/2 latent), and a sigmoid scaled to ``max_depth``."""

    def __init__(
        self, latent_channels: int = 4, channels: int = 64, downsample: int = 4, max_depth: float = 3.0
    ):
        super().__init__()
        layers: list[nn.Module] = [nn.Conv2d(latent_channels, channels, 1), nn.SiLU()]
        for _ in range(doublings(downsample)):
            layers += [
                nn.ConvTranspose2d(channels, channels, 3, stride=2, padding=1, output_padding=1),
                nn.SiLU(),
            ]
        layers.append(Float32(nn.Conv2d(channels, 1, 1)))
        self.layers = nn.Sequential(*layers)
        self.max_depth = max_depth

    def forward(
        self,
        latent: torch.Tensor,
        rgb: torch.Tensor,
        refined_depth: torch.Tensor | None,
        refined_uncertainty: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Depth from the latent alone (the frame is not used: the paper's decoder)."""
        return torch.sigmoid(self.layers(latent)) * self.max_depth


class FrameFeatures(NamedTuple):
    """:meth:`GuidedDepthDecoder.frame_features`: (B, 1, H, W) base depth, (B, C, H, W) guide features."""

    base: torch.Tensor
    guide: torch.Tensor


def add_per_frame(chains: torch.Tensor, per_frame: torch.Tensor) -> torch.Tensor:
    """``chains`` (B * n, ...: each frame's n chains consecutive) plus ``per_frame`` (B, ...), broadcast over
    the chains without copying it n times."""
    frames = per_frame.shape[0]
    return (chains.unflatten(0, (frames, -1)) + per_frame[:, None]).flatten(0, 1)


class GuidedDepthDecoder(nn.Module):
    """Final latent -> depth at full resolution, as a bounded correction of the refined depth, guided by the frame.

    The light decoder's stride-2 transposed convolutions overlap unevenly and print a period-4 grid over the
    whole frame (checkerboard artefacts), and a depth decoded from H/4 latents alone is no sharper than they are.
    Here the latent's features are upsampled bilinearly and convolved (resize-convolution), joined with
    full-resolution features of the RGB and the refined depth, and the head adds at most ``max_residual`` metres
    to the refined depth (to ``max_depth / 2`` for only-RGB conditioning). Its last layer starts at zero, so an
    untrained decoder returns the refined depth: what is right in it (the sensor's depth off the glass) stays.
    With ``uses_uncertainty`` the guide also reads the refined depth's uncertainty: where to correct it.
    """

    def __init__(
        self,
        latent_channels: int = 4,
        channels: int = 16,
        downsample: int = 4,
        max_depth: float = 3.0,
        max_residual: float = 0.5,
        uses_uncertainty: bool = False,
    ):
        super().__init__()
        layers: list[nn.Module] = [nn.Conv2d(latent_channels, channels, 1), nn.SiLU()]
        for _ in range(doublings(downsample)):
            layers += [
                nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
                nn.Conv2d(channels, channels, 3, padding=1),
                nn.SiLU(),
            ]
        self.latent_path = nn.Sequential(*layers)
        self.uses_uncertainty = uses_uncertainty
        self.guide = nn.Sequential(
            nn.Conv2d(5 + uses_uncertainty, channels, 3, padding=1),
            nn.SiLU(),
            nn.Conv2d(channels, channels, 3, padding=1),
            nn.SiLU(),
        )
        last = nn.Conv2d(channels, 1, 3, padding=1)
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
        self.head = nn.Sequential(nn.Conv2d(2 * channels, channels, 3, padding=1), nn.SiLU(), Float32(last))
        self.max_depth = max_depth
        self.max_residual = max_residual

    def forward(
        self,
        latent: torch.Tensor,
        rgb: torch.Tensor,
        refined_depth: torch.Tensor | None,
        refined_uncertainty: torch.Tensor | None = None,
    ) -> torch.Tensor:
        return self.decode(latent, self.frame_features(rgb, refined_depth, refined_uncertainty))

    def frame_features(
        self,
        rgb: torch.Tensor,
        refined_depth: torch.Tensor | None,
        refined_uncertainty: torch.Tensor | None = None,
    ) -> FrameFeatures:
        """What the decoder takes from the frame: the base depth, and the guide's share of the head's first
        convolution (half of it, at full resolution): the same for every chain of a frame, computed once."""
        base = (
            refined_depth if refined_depth is not None else rgb.new_full(rgb[:, :1].shape, self.max_depth / 2)
        )
        x = depth_guide(rgb, base, refined_uncertainty, self.max_depth, self.uses_uncertainty)
        guide = self.guide(x)
        first = self.head[0]
        weight = first.weight[:, first.in_channels - guide.shape[1] :]
        return FrameFeatures(base, F.conv2d(guide, weight.to(guide.dtype), first.bias, padding=first.padding))

    def decode(self, latent: torch.Tensor, frame: FrameFeatures) -> torch.Tensor:
        """Depth from latents and the :meth:`frame_features` of their frames (one per frame, each frame's
        chains consecutive in ``latent``)."""
        features = resize_to(self.latent_path(latent), frame.base.shape[-2:])
        first = self.head[0]
        weight = first.weight[:, : features.shape[1]]
        h = F.conv2d(features, weight.to(features.dtype), padding=first.padding)
        residual = self.head[1:](add_per_frame(h, frame.guide.to(features.dtype)))
        return add_per_frame(self.max_residual * torch.tanh(residual), frame.base.float()).clamp(min=0.0)
