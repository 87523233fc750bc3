"""Published weights: a trained method in ``weights/<name>/``, without its training runs.

A folder holds ``weights.json`` (format, working resolution, and per part: file, sha256, stage, model config),
one ``<part>.safetensors`` per network (weights only, half precision where it holds the accuracy) and
``MODEL_CARD.md`` (data, commands, metrics). Parts: ``priors`` (mask, boundaries, normals), ``transdiff`` (the
diffusion with its depth codec) and ``regression`` (the baseline). The part configs name no checkpoint: the
TransDiff part gets its priors from the ``priors`` part. ``transdiff-export`` (:mod:`transdiff.cli.export`)
writes a folder from runs; :func:`load_part` reads one back, refusing a changed file, another format or a missing
part by name.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from transdiff.io import file_sha256
from transdiff.models.base import PlatformModel
from transdiff.models.checkpoint import CheckpointError, build_stored_model, model_from_checkpoint
from transdiff.pretrained import SHIPPED_WEIGHTS, WEIGHTS_ENV, default_weights

#: bump when the folder's layout changes; a folder of another format is refused
WEIGHTS_FORMAT = 1
INDEX_FILE = "weights.json"
CARD_FILE = "MODEL_CARD.md"
REFERENCE_FILE = "reference.npz"

DTYPES = {"float16": torch.float16, "bfloat16": torch.bfloat16, "float32": torch.float32}


class WeightsError(CheckpointError):
    """A weights folder that cannot be used: missing or changed files, another format, a missing part."""


def _portable_config(config: Mapping) -> dict:
    """The model config with the paths of other runs' checkpoints removed: the folder brings those weights."""
    config = json.loads(json.dumps(config))
    if "autoencoder_checkpoint" in config:
        config["autoencoder_checkpoint"] = None
    if isinstance(config.get("refiner"), dict) and config["refiner"].get("priors_checkpoint"):
        config["refiner"]["priors_checkpoint"] = None
    return config


def export_weights(
    checkpoints: Mapping[str, str | Path | PlatformModel],
    out: Path,
    dtype: str = "float16",
    card: str = "",
    extra: Mapping | None = None,
    reference: Mapping[str, np.ndarray] | None = None,
) -> Path:
    """Write ``out`` from ``{part: checkpoint}``; the folder appears whole or not at all. A part given as a
    model of a published folder (:func:`load_part`) keeps its file, byte for byte where the dtype is the same,
    so one part of a published set can be replaced. ``extra`` (metrics, commands, data) is stored in
    ``weights.json``; ``card`` becomes the top of ``MODEL_CARD.md``; ``reference`` (a frame and the
    full-precision depth of it) is saved as ``reference.npz``."""
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}, got {dtype!r}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        parts, image_size = {}, None
        for part, checkpoint in checkpoints.items():
            published = getattr(checkpoint, "published", None)
            if published is not None and published["dtype"] == dtype:
                image_size = image_size or checkpoint.image_size
                shutil.copyfile(published["path"], work / published["file"])
                parts[part] = {k: v for k, v in published.items() if k != "path"}
                continue
            if isinstance(checkpoint, PlatformModel):
                model, checkpoint = checkpoint, (published or {}).get("source_checkpoint", "")
            else:
                model = model_from_checkpoint(checkpoint)
            image_size = image_size or model.image_size
            state = {
                k: (v.to(DTYPES[dtype]) if v.is_floating_point() else v).contiguous()
                for k, v in model.state_dict().items()
            }
            file = f"{part}.safetensors"
            save_file(state, str(work / file), metadata={"format": str(WEIGHTS_FORMAT), "stage": model.stage})
            parts[part] = {
                "file": file,
                "sha256": file_sha256(work / file),
                "stage": model.stage,
                "dtype": dtype,
                "parameters": sum(p.numel() for p in model.parameters()),
                "source_checkpoint": str(checkpoint),
                "model_config": _portable_config(model.model_config),
            }
        index = {
            "format": WEIGHTS_FORMAT,
            "image_size": list(image_size) if image_size else None,
            "parts": parts,
        } | dict(extra or {})
        (work / INDEX_FILE).write_text(json.dumps(index, indent=1) + "\n")
        if reference is not None:
            np.savez_compressed(work / REFERENCE_FILE, **reference)
        files = "\n".join(
            f"| {p} | `{e['file']}` | {e['stage']} | {e['parameters']:,} | {e['dtype']} | `{e['sha256']}` |"
            for p, e in parts.items()
        )
        (work / CARD_FILE).write_text(
            f"{card.strip()}\n\n## Files\n\n| part | file | stage | parameters | dtype | sha256 |\n"
            f"|---|---|---|---:|---|---|\n{files}\n"
        )
        work.chmod(0o755)
        if out.exists():
            shutil.rmtree(out)  # one published set: the new one replaces it
        work.rename(out)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return out


def read_index(folder: str | Path | None = None) -> dict:
    folder = Path(folder) if folder is not None else default_weights()
    path = folder / INDEX_FILE
    if not path.is_file():
        raise WeightsError(
            f"{path}: no weights index; pass a folder written by transdiff-export, or set {WEIGHTS_ENV} "
            f"to one (the shipped one is {SHIPPED_WEIGHTS})"
        )
    try:
        index = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise WeightsError(
            f"{path}: not valid JSON ({error}); restore it (git checkout -- {path})"
        ) from error
    if index.get("format") != WEIGHTS_FORMAT:
        raise WeightsError(
            f"{path}: weights format {index.get('format')}, but this version reads format {WEIGHTS_FORMAT}: "
            "export the weights again with this version"
        )
    return index


def load_part(
    folder: str | Path | None,
    part: str,
    expected_stage: str | None = None,
    overrides: Mapping | None = None,
) -> PlatformModel:
    """The network ``part`` of a weights folder (None: :func:`default_weights`), built from its config
    (``overrides`` merged in, e.g. fewer inference steps), its file checked against its sha256."""
    folder = Path(folder) if folder is not None else default_weights()
    index = read_index(folder)
    entry = index["parts"].get(part)
    if entry is None:
        raise WeightsError(
            f"{folder / INDEX_FILE}: has no part '{part}' (it has {', '.join(index['parts'])})"
        )
    if expected_stage is not None and entry["stage"] != expected_stage:
        raise WeightsError(
            f"{folder}: part '{part}' is a '{entry['stage']}' model, expected '{expected_stage}'"
        )
    path = folder / entry["file"]
    if not path.is_file():
        raise WeightsError(
            f"{path}: missing; restore it (git checkout -- {path}) or export the weights again"
        )
    if file_sha256(path) != entry["sha256"]:
        raise WeightsError(
            f"{path}: its sha256 is not the one {INDEX_FILE} records: the file was changed or is corrupt "
            f"(a Git LFS pointer?); restore it (git checkout -- {path}) or export the weights again"
        )
    model = build_stored_model(entry["model_config"], overrides, str(path))
    state = load_file(str(path))
    reference = model.state_dict()
    state = {k: v.to(reference[k].dtype) if k in reference else v for k, v in state.items()}
    try:
        model.load_state_dict(state)
    except RuntimeError as error:
        raise WeightsError(f"{path}: does not fit the model its config builds ({error})") from error
    model.image_size = tuple(index["image_size"]) if index.get("image_size") else None
    #: where the part comes from: an export that keeps this part copies its file and its record
    model.published = entry | {"path": str(path)}
    return model
