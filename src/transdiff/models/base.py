"""What a model is to the platform.

:class:`PlatformModel` is what ``transdiff-train`` fits and checkpoints: trainable when it has parameters, its
optimizer from the config's factories, and a checkpoint payload from which :func:`transdiff.experiment.
model_from_checkpoint` rebuilds it. :class:`DepthCompletionModel` is a method that predicts depth for a batch;
metrics, image panels and saved predictions are callbacks reading ``{"depth": ...}`` from its evaluation steps.

A model is a plain ``torch.nn.Module`` that names Lightning's hooks (``training_step``, ``setup``...):
Lightning fits and tests it through :class:`transdiff.models.task.LightningTask`, and a trained model runs
without Lightning loaded (the pipeline, ``transdiff-infer``: two seconds of imports less).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

if TYPE_CHECKING:
    import lightning as L

#: Version of the platform's checkpoint payload; bump when its layout changes.
CHECKPOINT_FORMAT = 1

RGB_MEAN = (0.485, 0.456, 0.406)
RGB_STD = (0.229, 0.224, 0.225)


def network_input(rgb: torch.Tensor, raw_depth: torch.Tensor | None, max_depth: float) -> torch.Tensor:
    """Normalised RGB, then (when given) raw depth / max_depth and its validity: (B, 3 or 5, H, W)."""
    mean = rgb.new_tensor(RGB_MEAN).view(1, 3, 1, 1)
    std = rgb.new_tensor(RGB_STD).view(1, 3, 1, 1)
    x = (rgb - mean) / std
    if raw_depth is None:
        return x
    return torch.cat([x, raw_depth / max_depth, (raw_depth > 0).to(rgb.dtype)], dim=1)


class PlatformModel(nn.Module):
    #: The pipeline stage a checkpoint of this class belongs to (checked when a checkpoint is loaded).
    stage = "model"

    def __init__(
        self,
        optimizer: Callable[..., torch.optim.Optimizer] | None = None,
        scheduler: Callable[..., torch.optim.lr_scheduler.LRScheduler] | None = None,
    ):
        super().__init__()
        #: The model's config node (a plain dict), stored in checkpoints so that eval can rebuild the model.
        self.model_config: dict | None = None
        #: (H, W) of the frames it was trained on (from the datamodule; checkpoints store it for inference)
        self.image_size: tuple[int, int] | None = None
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        #: the LightningModule running this model's hooks now (:class:`~transdiff.models.task.LightningTask`);
        #: not a submodule: the task holds the model, not the other way round
        object.__setattr__(self, "task", None)
        # where .to() put the model, for a model that has no weights yet (a refiner before its priors load)
        self.register_buffer("device_anchor", torch.empty(0), persistent=False)

    # -- what Lightning gives a LightningModule, through the task that runs this model ---------------------

    @property
    def trainer(self) -> L.Trainer | None:
        """The trainer of the loop this model runs in, or None outside one."""
        task = self.task
        return task._trainer if task is not None else None

    @property
    def global_step(self) -> int:
        return self.trainer.global_step if self.trainer is not None else 0

    @property
    def device(self) -> torch.device:
        return self.device_anchor.device

    def log(self, name: str, value: Any, **options) -> None:
        """Lightning's ``self.log`` in a loop; nothing before the model first runs in one (a step called directly,
        as in a test)."""
        if self.task is not None:
            self.task.log(name, value, **options)

    def log_dict(self, values: dict, **options) -> None:
        if self.task is not None:
            self.task.log_dict(values, **options)

    @property
    def is_trainable(self) -> bool:
        return any(p.requires_grad for p in self.parameters())

    def load_published(self, source: PlatformModel) -> None:
        """Take every parameter of ``source``, a published model of this architecture: the start of a
        fine-tuning (``transdiff-train init_weights=<folder>``)."""
        self.load_state_dict(source.state_dict())

    def load_pretrained(self) -> None:
        """Where a model starts from published weights (an ImageNet encoder), load them: a training calls this
        first, so that ``init_weights`` and a resumed checkpoint replace them. Most models have none."""

    def parameter_groups(self) -> list[dict]:
        """The optimizer's parameter groups; a group's ``lr_scale`` multiplies the optimizer's rate for it."""
        return [{"params": [p for p in self.parameters() if p.requires_grad]}]

    def configure_optimizers(self):
        if self.optimizer_factory is None:
            raise ValueError(f"{type(self).__name__} has no optimizer in its config (model.optimizer)")
        optimizer = self.optimizer_factory(params=self.parameter_groups())
        for group in optimizer.param_groups:
            group["lr"] *= group.get("lr_scale", 1.0)
        if self.scheduler_factory is None:
            return optimizer
        scheduler = self.scheduler_factory(optimizer=optimizer)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["transdiff"] = {
            "format": CHECKPOINT_FORMAT,
            "stage": self.stage,
            "class": f"{type(self).__module__}.{type(self).__qualname__}",
            "model_config": self.model_config,
            "image_size": self._training_image_size(),
        }

    def _training_image_size(self) -> list[int] | None:
        datamodule = getattr(self.trainer, "datamodule", None)
        size = getattr(datamodule, "image_size", None) or self.image_size
        return list(size) if size else None


class DepthCompletionModel(PlatformModel):
    stage = "depth"

    def predict_depth(self, batch: dict) -> torch.Tensor:
        """Completed depth (B, 1, H, W) in metres for a batch of :class:`~transdiff.data.sample.DepthSample`."""
        raise NotImplementedError

    def validation_step(self, batch: dict, batch_idx: int) -> dict:
        return {"depth": self.predict_depth(batch)}

    def test_step(self, batch: dict, batch_idx: int) -> dict:
        return {"depth": self.predict_depth(batch)}

    def predict_step(self, batch: dict, batch_idx: int) -> dict:
        return {"depth": self.predict_depth(batch), "sample_id": batch["sample_id"]}
