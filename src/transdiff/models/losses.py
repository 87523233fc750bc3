"""Pixel losses for depth completion."""

from __future__ import annotations

import torch
from torch import nn


def _weighted_mean(values: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    return (values * weight).sum() / weight.sum().clamp(min=1.0)


class MaskedL1GradientLoss(nn.Module):
    """L1 on pixels with ground truth (transparent pixels weighted up), plus L1 between the horizontal and
    vertical depth differences of prediction and ground truth, which keeps object edges sharp."""

    def __init__(self, transparent_weight: float = 5.0, gradient_weight: float = 0.5):
        super().__init__()
        self.transparent_weight = transparent_weight
        self.gradient_weight = gradient_weight

    def forward(self, pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        valid = (gt > 0).to(pred.dtype)
        weight = valid * (1.0 + (self.transparent_weight - 1.0) * mask.to(pred.dtype))
        l1 = _weighted_mean((pred - gt).abs(), weight)
        gradient = pred.new_zeros(())
        for dim in (-1, -2):
            n = pred.shape[dim]
            pred_diff = pred.narrow(dim, 1, n - 1) - pred.narrow(dim, 0, n - 1)
            gt_diff = gt.narrow(dim, 1, n - 1) - gt.narrow(dim, 0, n - 1)
            both = valid.narrow(dim, 1, n - 1) * valid.narrow(dim, 0, n - 1)
            gradient = gradient + _weighted_mean((pred_diff - gt_diff).abs(), both)
        return {"loss": l1 + self.gradient_weight * gradient, "l1": l1, "gradient": gradient}
