"""A small UNet: the direct-regression baseline's network and a building block of later stages."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


def conv_block(in_channels: int, out_channels: int, groups: int = 8, normalize: bool = True) -> nn.Sequential:
    """Two 3x3 conv + GroupNorm + SiLU; GroupNorm because depth batches are small. ``normalize=False`` where the
    absolute level of the input matters (a depth autoencoder): GroupNorm removes each image's mean."""
    layers: list[nn.Module] = []
    for channels_in in (in_channels, out_channels):
        layers.append(nn.Conv2d(channels_in, out_channels, 3, padding=1, bias=not normalize))
        if normalize:
            layers.append(nn.GroupNorm(min(groups, out_channels), out_channels))
        layers.append(nn.SiLU(inplace=True))
    return nn.Sequential(*layers)


class Float32(nn.Module):
    """Runs ``module`` in float32 even under bf16 autocast: bf16's 8-bit mantissa would quantize depth in metres
    to ~6 mm steps at the input and output layers of depth networks."""

    def __init__(self, module: nn.Module):
        super().__init__()
        self.module = module

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast(x.device.type, enabled=False):
            return self.module(x.float())


class UNet(nn.Module):
    """Encoder of ``widths`` (halving resolution between levels), decoder with skip connections."""

    def __init__(self, in_channels: int, out_channels: int = 1, widths: Sequence[int] = (32, 64, 128, 256)):
        super().__init__()
        widths = list(widths)
        self.encoders = nn.ModuleList()
        previous = in_channels
        for width in widths:
            self.encoders.append(conv_block(previous, width))
            previous = width
        self.decoders = nn.ModuleList(
            conv_block(widths[i + 1] + widths[i], widths[i]) for i in reversed(range(len(widths) - 1))
        )
        self.head = nn.Conv2d(widths[0], out_channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        for level, encoder in enumerate(self.encoders):
            if level:
                x = F.max_pool2d(x, 2, ceil_mode=True)
            x = encoder(x)
            skips.append(x)
        for decoder, skip in zip(self.decoders, reversed(skips[:-1]), strict=True):
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = decoder(torch.cat([x, skip], dim=1))
        return self.head(x)
