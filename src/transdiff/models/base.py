"""What every depth-completion method is to the platform: a LightningModule that predicts depth for a batch.

Metrics, image panels and saved predictions are callbacks that read ``{"depth": ...}`` from the evaluation
steps, so a method only has to say how it predicts (and, if it learns, how it trains).
"""

from __future__ import annotations

import lightning as L
import torch

#: Version of the platform's checkpoint payload; bump when its layout changes.
CHECKPOINT_FORMAT = 1


class DepthCompletionModel(L.LightningModule):
    #: The pipeline stage a checkpoint of this class belongs to (checked when a checkpoint is loaded).
    stage = "depth"

    def __init__(self):
        super().__init__()
        #: The model's config node (a plain dict), stored in checkpoints so that eval can rebuild the model.
        self.model_config: dict | None = None

    def predict_depth(self, batch: dict) -> torch.Tensor:
        """Completed depth (B, 1, H, W) in metres for a batch of :class:`~transdiff.data.sample.DepthSample`."""
        raise NotImplementedError

    @property
    def is_trainable(self) -> bool:
        return any(p.requires_grad for p in self.parameters())

    def validation_step(self, batch: dict, batch_idx: int) -> dict:
        return {"depth": self.predict_depth(batch)}

    def test_step(self, batch: dict, batch_idx: int) -> dict:
        return {"depth": self.predict_depth(batch)}

    def predict_step(self, batch: dict, batch_idx: int) -> dict:
        return {"depth": self.predict_depth(batch), "sample_id": batch["sample_id"]}

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["transdiff"] = {
            "format": CHECKPOINT_FORMAT,
            "stage": self.stage,
            "class": f"{type(self).__module__}.{type(self).__qualname__}",
            "model_config": self.model_config,
        }
