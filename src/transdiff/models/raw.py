"""The sensor itself: the lower bound every table needs."""

from __future__ import annotations

import torch

from transdiff.models.base import DepthCompletionModel


class RawDepth(DepthCompletionModel):
    """Returns the raw depth unchanged (0 where the sensor returned nothing)."""

    stage = "raw"

    def predict_depth(self, batch: dict) -> torch.Tensor:
        return batch["raw_depth"]
