"""Build the refined-depth cache (``transdiff-refine``): the refiner's depth and priors of every sample, written
once for the diffusion stage to read (:mod:`transdiff.data.refined_cache`)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Subset
from tqdm import tqdm

from transdiff.data.dataset import FrameDataset
from transdiff.data.refined_cache import KEY_FILE, StaleCacheError, check_key
from transdiff.io import safe_name, write_atomic
from transdiff.models.cleargrasp import ClearGraspBaseline


def build_cache(
    model: ClearGraspBaseline,
    datasets: list[FrameDataset | Subset],
    directory: str | Path,
    batch_size: int = 4,
    overwrite: bool = False,
) -> dict[str, int]:
    """Refine every sample of ``datasets`` (readers, or a ``Subset`` of one: the train frames a stage trains on)
    into ``directory``; samples already there (same key) are skipped, so an interrupted build continues. Returns
    counts of computed and skipped samples."""
    directory = Path(directory)
    parts = [(d.dataset, list(d.indices)) if isinstance(d, Subset) else (d, range(len(d))) for d in datasets]
    key = model.cache_key(parts[0][0].image_size if parts else None)
    if (directory / KEY_FILE).is_file():
        try:
            check_key(directory, key)
        except StaleCacheError:
            if not overwrite:
                raise
            shutil.rmtree(directory)
    directory.mkdir(parents=True, exist_ok=True)
    write_atomic(directory / KEY_FILE, lambda tmp: tmp.write_text(json.dumps(key, indent=1, sort_keys=True)))
    model.setup("predict")
    counts = {"computed": 0, "skipped": 0}
    for dataset, indices in parts:
        todo = [
            i for i in indices if not (directory / f"{safe_name(dataset.frames[i].sample_id)}.npz").is_file()
        ]
        counts["skipped"] += len(indices) - len(todo)
        loader = DataLoader(Subset(dataset, todo), batch_size=batch_size)
        for batch in tqdm(loader, desc=f"refined depth ({dataset.split}) -> {directory}", unit="batch"):
            with torch.no_grad():
                refined = model.refine(batch)
            for i, sample_id in enumerate(batch["sample_id"]):
                arrays = {
                    "depth": refined["depth"][i, 0].cpu().numpy().astype(np.float32),
                    "mask_prob": refined["mask_prob"][i, 0].cpu().numpy().astype(np.float16),
                    "boundary_prob": refined["boundary_prob"][i].cpu().numpy().astype(np.float16),
                    "normals": refined["normals"][i].cpu().numpy().astype(np.float16),
                }
                if "uncertainty" in refined:
                    arrays["uncertainty"] = refined["uncertainty"][i, 0].cpu().numpy().astype(np.float16)
                write_atomic(
                    directory / f"{safe_name(sample_id)}.npz", lambda tmp, a=arrays: np.savez(tmp, **a)
                )
                counts["computed"] += 1
    return counts
