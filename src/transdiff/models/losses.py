"""Pixel losses for depth completion."""

from __future__ import annotations

import torch
from torch import nn


def _weighted_mean(values: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    return (values * weight).sum() / weight.sum().clamp(min=1.0)


def glass_offset_error(pred: torch.Tensor, gt: torch.Tensor, glass_ids: torch.Tensor | None) -> torch.Tensor:
    """The mean over glasses of |mean signed error over the glass's pixels with ground truth|: how far each glass
    as a whole is placed, each glass counted once whatever its size (pred, gt: (B, 1, H, W) metres; glass_ids:
    (B, 1, H, W) integers, 0 = no glass; None, a batch without instances, is refused). Zero where the batch has
    no glass."""
    if glass_ids is None:
        raise ValueError(
            "the glass offset term (glass_offset_weight) needs each glass's instance: the batch has no glass_ids "
            "(a dataset without instance maps: set the model's glass_offset_weight=0)"
        )
    valid = (gt > 0) & (glass_ids > 0)
    if not valid.any():
        return pred.new_zeros(())
    ids = glass_ids.to(torch.long)
    frame = torch.arange(pred.shape[0], device=pred.device).view(-1, 1, 1, 1).expand_as(ids)
    group = (frame * (int(ids.max()) + 1) + ids)[valid]
    _, group = torch.unique(group, return_inverse=True)
    count = torch.zeros(int(group.max()) + 1, dtype=pred.dtype, device=pred.device)
    count = count.index_add(0, group, torch.ones_like(group, dtype=pred.dtype))
    error = torch.zeros_like(count).index_add(0, group, (pred - gt)[valid])
    return (error / count).abs().mean()


class MaskedL1GradientLoss(nn.Module):
    """L1 on pixels with ground truth (transparent pixels weighted up), plus L1 between the horizontal and
    vertical depth differences of prediction and ground truth, which keeps object edges sharp.
    ``glass_offset_weight`` adds :func:`glass_offset_error` (the batch's ``glass_ids`` needed): a per-pixel loss
    lets a network trade one glass's offset against another's pixels; this term asks for each glass's placement."""

    def __init__(
        self, transparent_weight: float = 5.0, gradient_weight: float = 0.5, glass_offset_weight: float = 0.0
    ):
        super().__init__()
        self.transparent_weight = transparent_weight
        self.gradient_weight = gradient_weight
        self.glass_offset_weight = glass_offset_weight

    def forward(
        self, pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor, glass_ids: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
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
        losses = {"loss": l1 + self.gradient_weight * gradient, "l1": l1, "gradient": gradient}
        if self.glass_offset_weight:
            losses["glass_offset"] = glass_offset_error(pred, gt, glass_ids)
            losses["loss"] = losses["loss"] + self.glass_offset_weight * losses["glass_offset"]
        return losses


class ScaleInvariantLoss(nn.Module):
    """Eigen et al.'s scale-invariant error, the paper's L_pixel, over pixels with ground truth:

    ``sqrt(mean(d^2) + sign * lambda_ * mean(d)^2)`` with d = pred - gt (or log pred - log gt, ``log_depth``).
    The paper prints ``sign = +1``; Eigen's loss, and DiffusionDepth's and DDP's use of it (on log depth,
    lambda = 0.85), have ``-1``, which forgives part of a global scale error. Both are config, -1 the default.
    """

    def __init__(self, lambda_: float = 0.85, sign: float = -1.0, log_depth: bool = True, eps: float = 1e-6):
        super().__init__()
        if sign not in (-1.0, 1.0):
            raise ValueError(f"scale-invariant loss sign must be -1 or +1, got {sign}")
        if not 0.0 <= lambda_ <= 1.0:
            raise ValueError(f"scale-invariant loss lambda must be in [0, 1], got {lambda_}")
        self.lambda_ = lambda_
        self.sign = sign
        self.log_depth = log_depth
        self.eps = eps

    def forward(self, pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
        valid = gt > 0
        if not valid.any():
            return pred.sum() * 0.0
        p, g = pred.float()[valid], gt.float()[valid]
        d = (p.clamp(min=self.eps).log() - g.log()) if self.log_depth else p - g
        value = (d**2).mean() + self.sign * self.lambda_ * d.mean() ** 2
        return value.clamp(min=self.eps).sqrt()
