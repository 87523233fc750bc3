"""A :class:`~transdiff.models.base.PlatformModel` as Lightning's ``LightningModule``: what the trainer fits,
validates, tests and checkpoints.

The model stays a plain ``nn.Module`` (the pipeline loads no Lightning); the task holds it and hands it each of
Lightning's hooks that the model defines (Lightning's own default where it does not). Checkpoints hold the
model's own state dict, under its own keys: a checkpoint of the task loads into the model alone, and the
model's checkpoints into the task. One class for every model, so that DDP's spawned processes unpickle it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import lightning as L

from transdiff.models.base import PlatformModel

#: the hooks a model may define, handed over when it does
HOOKS = (
    "setup",
    "configure_optimizers",
    "training_step",
    "validation_step",
    "test_step",
    "predict_step",
    "on_fit_start",
    "on_test_start",
    "on_predict_start",
    "on_validation_epoch_end",
    "on_test_epoch_end",
    "on_save_checkpoint",
)


def _forward_hook(name: str):
    def hook(self, *args, **kwargs):
        own = getattr(self.model, name, None)
        if own is None:
            return getattr(L.LightningModule, name)(self, *args, **kwargs)
        return own(*args, **kwargs)

    hook.__name__ = name
    hook.__qualname__ = f"LightningTask.{name}"
    return hook


class LightningTask(L.LightningModule):
    """Lightning's view of ``model`` (:func:`as_lightning`)."""

    def __init__(self, model: PlatformModel):
        super().__init__()
        if not isinstance(model, PlatformModel):
            raise TypeError(f"LightningTask runs a transdiff PlatformModel, not {type(model).__name__}")
        self.model = model
        object.__setattr__(model, "task", self)
        self.register_load_state_dict_pre_hook(_model_keys_under_prefix)

    @property
    def stage(self) -> str:
        return self.model.stage

    def forward(self, *args, **kwargs):
        return self.model(*args, **kwargs)

    def state_dict(self, *args, **kwargs) -> dict[str, Any]:
        return self.model.state_dict(*args, **kwargs)

    def load_state_dict(self, state_dict: Mapping[str, Any], strict: bool = True, assign: bool = False):
        return self.model.load_state_dict(state_dict, strict=strict, assign=assign)


def _model_keys_under_prefix(task, state_dict, prefix, *_) -> None:
    """A task inside another module (Lightning's ``EMAWeightAveraging`` wraps it in an ``AveragedModel``) saves
    the model's own keys under its prefix (:meth:`LightningTask.state_dict`) but is loaded child by child, which
    looks for them under ``prefix + "model."``: this moves every one of them there (all of them: a model may have
    a child of its own called ``model``), so that such a run resumes."""
    for key in [k for k in state_dict if k.startswith(prefix)]:
        state_dict[prefix + "model." + key[len(prefix) :]] = state_dict.pop(key)


for _name in HOOKS:
    setattr(LightningTask, _name, _forward_hook(_name))


def as_lightning(model: PlatformModel | LightningTask) -> LightningTask:
    """The task that runs ``model`` in Lightning's loops (a task as it is)."""
    return model if isinstance(model, LightningTask) else LightningTask(model)
