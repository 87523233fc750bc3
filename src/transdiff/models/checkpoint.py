"""Models from checkpoints: read a checkpoint file with errors that say what is wrong, and rebuild the model from
the config stored in it. The runs (:mod:`transdiff.experiment`), the models that load earlier stages' checkpoints
and the pipeline all load through here.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigKeyError

from transdiff.configs import upgrade_model_config
from transdiff.models.base import CHECKPOINT_FORMAT, PlatformModel


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: missing, corrupt, or of another stage or format."""


def build_model(cfg_model: DictConfig) -> PlatformModel:
    model = instantiate(cfg_model)
    if not isinstance(model, PlatformModel):
        raise TypeError(f"model config builds {type(model).__name__}, which is not a transdiff PlatformModel")
    model.model_config = OmegaConf.to_container(cfg_model, resolve=True)
    return model


def load_checkpoint(path: str | Path, map_location: str = "cpu") -> dict:
    """Read a checkpoint file with errors that say what is wrong with it."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(
            f"{path}: checkpoint does not exist; pass ckpt_path=<run>/checkpoints/<file>.ckpt"
        )
    try:
        checkpoint = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as error:  # torch raises RuntimeError, EOFError, UnpicklingError... for broken files
        raise CheckpointError(
            f"{path}: not a readable checkpoint ({type(error).__name__}: {error}); the file is corrupt or truncated "
            "(an interrupted save?): use another checkpoint of the run, e.g. the best one"
        ) from error
    if not isinstance(checkpoint, dict) or "state_dict" not in checkpoint:
        raise CheckpointError(f"{path}: not a Lightning checkpoint (no state_dict)")
    return checkpoint


def build_stored_model(config: Mapping, overrides: Mapping | None, source: str) -> PlatformModel:
    """The model of a stored config (a checkpoint's or a weights folder's), upgraded to this version, with
    ``overrides`` merged in; ``source`` names where it was stored in errors."""
    stored = OmegaConf.create(upgrade_model_config(config))
    return build_model(_merge_overrides(stored, overrides, source) if overrides else stored)


def _merge_overrides(stored: DictConfig, overrides: Mapping, source: str) -> DictConfig:
    """``stored`` with ``overrides`` merged in; a key that ``stored`` lacks is a typo, not a new setting."""
    OmegaConf.set_struct(stored, True)
    try:
        return OmegaConf.merge(stored, overrides)
    except ConfigKeyError as error:
        node = error.parent_node if isinstance(error.parent_node, DictConfig) else stored
        raise CheckpointError(
            f"{source}: model_overrides key '{error.full_key}' is not in the stored model config; "
            f"valid keys there: {', '.join(sorted(str(k) for k in node))}"
        ) from error


def model_from_checkpoint(
    path: str | Path, expected_stage: str | None = None, overrides: Mapping | None = None
) -> PlatformModel:
    """Rebuild a model from the config stored in its checkpoint, with ``overrides`` merged in (e.g. fewer
    inference steps than it was trained with), and load its weights."""
    checkpoint = load_checkpoint(path)
    meta = checkpoint.get("transdiff")
    if not meta or meta.get("model_config") is None:
        raise CheckpointError(f"{path}: holds no TransDiff model config; was it written by transdiff-train?")
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{path}: checkpoint format {meta.get('format')} but this version reads format {CHECKPOINT_FORMAT}"
        )
    if expected_stage is not None and meta.get("stage") != expected_stage:
        raise CheckpointError(
            f"{path}: is a '{meta.get('stage')}' checkpoint, expected a '{expected_stage}' one"
        )
    model = build_stored_model(meta["model_config"], overrides, str(path))
    model.load_state_dict(checkpoint["state_dict"])
    model.image_size = tuple(meta["image_size"]) if meta.get("image_size") else None
    return model
