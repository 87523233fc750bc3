"""Training augmentation on whole batches (after transfer to the device), built from kornia's augmentations.

A horizontal flip must move every part of a sample together: the images, the principal point, and the sign of
the normals' x component. Colour jitter touches the RGB image only. The batch gains ``flipped`` (B,) bool, so
that per-sample caches (the diffusion stage's ground-truth latents) can tell a mirrored sample from its original.
"""

from __future__ import annotations

import kornia.augmentation as KA
import torch
from torch import nn


class BatchAugmentation(nn.Module):
    def __init__(
        self,
        flip_probability: float = 0.5,
        color_probability: float = 0.8,
        brightness: float = 0.2,
        contrast: float = 0.2,
        saturation: float = 0.2,
        hue: float = 0.02,
    ):
        super().__init__()
        self.flip = KA.RandomHorizontalFlip(p=flip_probability)
        self.color = KA.ColorJiggle(brightness, contrast, saturation, hue, p=color_probability)

    @torch.no_grad()
    def forward(self, batch: dict) -> dict:
        out = dict(batch)
        out["rgb"] = self.color(batch["rgb"]).clamp(0, 1)
        images = (
            "rgb",
            "raw_depth",
            "gt_depth",
            "mask",
            "boundaries",
            "normals",
            "glass_ids",
            "refined_depth",
            "refined_uncertainty",
        )
        spatial = [key for key in images if key in batch]
        stacked = torch.cat([out[key].to(torch.float32) for key in spatial], dim=1)
        stacked = self.flip(stacked)
        flipped = self.flip._params["batch_prob"].to(stacked.device).bool()
        channels = 0
        for key in spatial:
            width = out[key].shape[1]
            out[key] = stacked[:, channels : channels + width].to(batch[key].dtype)
            channels += width
        if flipped.any():
            normals = out["normals"].clone()
            normals[flipped, 0] = -normals[flipped, 0]
            out["normals"] = normals
            K = batch["K"].clone()
            image_width = batch["rgb"].shape[-1]
            K[flipped, 0, 2] = image_width - 1 - K[flipped, 0, 2]
            out["K"] = K
        out["flipped"] = flipped
        return out
