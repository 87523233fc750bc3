"""The initially refined depth (priors + global optimization) of every sample, computed once and kept on disk.

The diffusion stage is conditioned on it every epoch; recomputing the global optimization each time would cost
more than the training. A cache folder holds ``key.json`` (what made it: the priors checkpoint's content hash or
"oracle", the global-optimization settings, the image size) and one ``<sample>.npz`` per sample. A cache made by
other priors or settings is refused, never silently reused.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from transdiff.data.dataset import FrameDataset
from transdiff.io import file_sha256, safe_name, write_atomic
from transdiff.models.cleargrasp import ClearGraspBaseline

CACHE_FORMAT = 1
KEY_FILE = "key.json"


class StaleCacheError(RuntimeError):
    """A refined-depth cache made by other priors or settings than the ones asked for."""


def cache_key(model: ClearGraspBaseline, image_size: tuple[int, int] | None) -> dict:
    """Everything that decides the cached values: the priors (by content, not path) and the solver settings."""
    priors = "oracle" if model.oracle else {"sha256": file_sha256(model.priors_checkpoint)}
    return {
        "format": CACHE_FORMAT,
        "priors": priors,
        "mask_dilation_px": model.mask_dilation_px,
        "min_boundary_weight": model.min_boundary_weight,
        "depth2depth": asdict(model.depth2depth),
        "surface_hits": asdict(model.surface_hits) if model.surface_hits is not None else None,
        "image_size": list(image_size) if image_size is not None else None,
    }


def read_key(directory: Path) -> dict:
    """What made the cache in ``directory`` (its ``key.json``)."""
    path = directory / KEY_FILE
    if not path.is_file():
        raise StaleCacheError(
            f"{directory}: no {KEY_FILE}; not a refined-depth cache. Build it with transdiff-refine "
            "(same data and checkpoints.priors), or set data.refined_cache=null to run the global "
            "optimization at every step instead"
        )
    return json.loads(path.read_text())


def check_key(directory: Path, key: dict) -> None:
    found = read_key(directory)
    if found != key:
        differing = sorted(k for k in key.keys() | found.keys() if key.get(k) != found.get(k))
        raise StaleCacheError(
            f"{directory}: cache was made with other {', '.join(differing)} than asked for; rebuild it with "
            "transdiff-refine overwrite=true, or point to another cache folder"
        )


def build_cache(
    model: ClearGraspBaseline,
    datasets: list[FrameDataset],
    directory: str | Path,
    batch_size: int = 4,
    overwrite: bool = False,
) -> dict[str, int]:
    """Refine every sample of ``datasets`` into ``directory``; samples already there (same key) are skipped, so
    an interrupted build continues. Returns counts of computed and skipped samples."""
    directory = Path(directory)
    key = cache_key(model, datasets[0].image_size if datasets else None)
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
    for dataset in datasets:
        todo = [
            i
            for i, f in enumerate(dataset.frames)
            if not (directory / f"{safe_name(f.sample_id)}.npz").is_file()
        ]
        counts["skipped"] += len(dataset) - len(todo)
        loader = DataLoader(torch.utils.data.Subset(dataset, todo), batch_size=batch_size)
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
                write_atomic(
                    directory / f"{safe_name(sample_id)}.npz", lambda tmp, a=arrays: np.savez(tmp, **a)
                )
                counts["computed"] += 1
    return counts


class RefinedDepthCache:
    """Reads a cache. With ``key`` (from :func:`cache_key` of the wanted refiner) it first checks that the cache
    was made by it; without, it only checks the image size, and :attr:`key` says what made it."""

    def __init__(
        self, directory: str | Path, key: dict | None = None, image_size: tuple[int, int] | None = None
    ):
        self.directory = Path(directory)
        if key is not None:
            check_key(self.directory, key)
        self.key = read_key(self.directory)
        if image_size is not None and self.key.get("image_size") != list(image_size):
            raise StaleCacheError(
                f"{self.directory}: cache was made at image size {self.key.get('image_size')}, the data is read at "
                f"{list(image_size)}; rebuild it with transdiff-refine at this data.image_size"
            )

    def _path(self, sample_id: str) -> Path:
        path = self.directory / f"{safe_name(sample_id)}.npz"
        if not path.is_file():
            raise KeyError(
                f"{path}: sample {sample_id!r} is not in the refined-depth cache; run transdiff-refine"
            )
        return path

    def __getitem__(self, sample_id: str) -> dict[str, np.ndarray]:
        with np.load(self._path(sample_id)) as data:
            return {name: data[name].astype(np.float32) for name in data.files}

    def depth(self, sample_id: str) -> np.ndarray:
        """Only the refined depth (H, W) of a sample: what a data loader needs, without decoding the priors."""
        with np.load(self._path(sample_id)) as data:
            return data["depth"].astype(np.float32)
