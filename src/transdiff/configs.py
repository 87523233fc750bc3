"""Config nodes into the dataclasses that hold them: the one path from YAML to the generator's, the grasp
benchmark's and the planner's settings, strict everywhere (a key a dataclass lacks is a typo, and says so)."""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Iterable, Mapping


def plain(values) -> dict:
    """A mapping, or an OmegaConf node resolved to one."""
    from omegaconf import DictConfig, OmegaConf

    if isinstance(values, DictConfig):
        return OmegaConf.to_container(values, resolve=True)
    return dict(values or {})


def _is_tuple(hint) -> bool:
    return (
        hint is tuple or typing.get_origin(hint) is tuple or any(_is_tuple(a) for a in typing.get_args(hint))
    )


def to_dataclass(cls, values, where: str, ignore: Iterable[str] = ()):
    """``cls`` from ``values``: nested dataclass fields from nested mappings, lists where a field holds a tuple
    as tuples, the defaults for what ``values`` leaves out; a key that is neither a field nor in ``ignore``
    raises ``ValueError`` naming ``where`` and the valid keys."""
    values = {k: v for k, v in plain(values).items() if k not in set(ignore)}
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; valid keys: {', '.join(sorted(fields))}")
    hints = typing.get_type_hints(cls)
    converted = {}
    for key, value in values.items():
        hint = hints[key]
        if dataclasses.is_dataclass(hint) and isinstance(value, Mapping):
            value = to_dataclass(hint, value, f"{where}.{key}")
        elif isinstance(value, list) and _is_tuple(hint):
            value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        converted[key] = value
    return cls(**converted)


#: model-config keys renamed since checkpoints were first written: old name -> new name
RENAMED_MODEL_KEYS = {"inference_steps": "num_inference_steps"}
#: settings added since checkpoints were first written, per class, with the value the runs before them had: a
#: stored config of the class gains them, so that ``model_overrides`` may set them on an earlier run
ADDED_MODEL_KEYS = {"transdiff.models.cleargrasp.ClearGraspBaseline": {"delete_threshold": 0.5}}


def upgrade_model_config(config: Mapping) -> dict:
    """A model config as stored in a checkpoint, a weights index or a ``metrics.json``, with the keys of
    :data:`RENAMED_MODEL_KEYS` under their current names and those of :data:`ADDED_MODEL_KEYS` at their earlier
    value where missing: runs of earlier versions stay readable."""
    config = plain(config)
    return _with_added_keys({RENAMED_MODEL_KEYS.get(k, k): v for k, v in config.items()})


def _with_added_keys(node):
    if not isinstance(node, dict):
        return node
    node = {k: _with_added_keys(v) for k, v in node.items()}
    return ADDED_MODEL_KEYS.get(node.get("_target_"), {}) | node
