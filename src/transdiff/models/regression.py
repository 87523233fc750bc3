"""Direct regression from RGB + raw depth to depth: the learned baseline of the paper's tables; and, over the
refined depth, the plain network that TransDiff's diffusion must beat at the same inputs and budget."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from transdiff.models.base import DepthCompletionModel, network_input
from transdiff.models.losses import MaskedL1GradientLoss


def fill_missing(depth: torch.Tensor) -> torch.Tensor:
    """Raw depth (B, 1, H, W) with its holes set to the image's median valid depth: a base to correct."""
    valid = depth > 0
    medians = torch.stack(
        [d[v].median() if v.any() else d.new_tensor(1.0) for d, v in zip(depth, valid, strict=True)]
    )
    return torch.where(valid, depth, medians.view(-1, 1, 1, 1))


#: what the network corrects: the raw depth (holes pre-filled) or the initially refined depth
BASES = ("raw", "refined")


class DepthRegression(DepthCompletionModel):
    """``net`` maps (rgb normalised, raw depth / max_depth, raw-depth validity) to a correction of the raw depth
    (holes pre-filled with the median depth), in units of ``max_depth``. The head starts at zero, so training
    starts from the sensor's depth and learns where, and by how much, the glass fooled it.

    ``base="refined"``: the net also takes the refined depth / max_depth (a sixth channel) and corrects it instead
    (the batch's ``refined_depth``, from ``data.refined_cache``): one forward pass with TransDiff's inputs, so that
    whether the diffusion learns more than a plain network of its condition's errors is measured, not assumed."""

    stage = "regression"

    def __init__(
        self,
        net: nn.Module,
        optimizer: Callable[..., torch.optim.Optimizer],
        scheduler: Callable[..., torch.optim.lr_scheduler.LRScheduler] | None = None,
        loss: nn.Module | None = None,
        max_depth: float = 3.0,
        base: str = "raw",
    ):
        super().__init__(optimizer, scheduler)
        if base not in BASES:
            raise ValueError(f"regression: base must be one of {BASES}, got {base!r}")
        channels = 6 if base == "refined" else 5
        first = next((m for m in net.modules() if isinstance(m, nn.Conv2d)), None)
        if first is not None and first.in_channels != channels:
            raise ValueError(
                f"regression: base={base} feeds the net {channels} channels, its first convolution takes "
                f"{first.in_channels}; set model.net.in_channels={channels}"
            )
        self.net = net
        self.base = base
        self.loss = loss or MaskedL1GradientLoss()
        self.max_depth = max_depth
        head = getattr(net, "head", None)
        if isinstance(head, nn.Conv2d):
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)

    def forward(
        self, rgb: torch.Tensor, raw_depth: torch.Tensor, refined_depth: torch.Tensor | None = None
    ) -> torch.Tensor:
        x = network_input(rgb, raw_depth, self.max_depth)
        if self.base == "refined":
            x = torch.cat([x, refined_depth / self.max_depth], dim=1)
            start = refined_depth
        else:
            start = fill_missing(raw_depth)
        return (start + self.max_depth * self.net(x)).clamp(min=0.0)

    def predict_depth(self, batch: dict) -> torch.Tensor:
        if self.base == "refined" and "refined_depth" not in batch:
            raise ValueError(
                "regression with base=refined corrects the refined depth, which the batch lacks: set "
                "data.refined_cache=<folder of transdiff-refine> (made with the priors it is evaluated with)"
            )
        return self(batch["rgb"], batch["raw_depth"], batch.get("refined_depth"))

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        losses = self.loss(
            self.predict_depth(batch), batch["gt_depth"], batch["mask"], batch.get("glass_ids")
        )
        self.log_dict(
            {f"train/{k}": v for k, v in losses.items()}, prog_bar=True, batch_size=batch["rgb"].shape[0]
        )
        return losses["loss"]

    def validation_step(self, batch: dict, batch_idx: int) -> dict:
        depth = self.predict_depth(batch)
        losses = self.loss(depth, batch["gt_depth"], batch["mask"], batch.get("glass_ids"))
        self.log("val/loss", losses["loss"], sync_dist=True, batch_size=batch["rgb"].shape[0])
        return {"depth": depth}
