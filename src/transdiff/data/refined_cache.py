"""The initially refined depth (priors + global optimization) of every sample, computed once and kept on disk:
its reader. :func:`transdiff.refine.build_cache` (``transdiff-refine``) writes it.

The diffusion stage is conditioned on it every epoch; recomputing the global optimization each time would cost
more than the training. A cache folder holds ``key.json`` (what made it: the priors checkpoint's content hash or
"oracle", the global-optimization settings, the image size) and one ``<sample>.npz`` per sample (``depth``, the
priors ``mask_prob``, ``boundary_prob``, ``normals`` and, since format 2, the refined depth's ``uncertainty``). A
cache made by other priors or settings, or in format 1, is refused, never silently reused.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from transdiff.io import safe_name

CACHE_FORMAT = 2
KEY_FILE = "key.json"


class StaleCacheError(RuntimeError):
    """A refined-depth cache made by other priors or settings than the ones asked for."""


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


class RefinedDepthCache:
    """Reads a cache. With ``key`` (:meth:`ClearGraspBaseline.cache_key` of the wanted
    refiner) it first checks that the cache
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

    def conditioning(self, sample_id: str) -> dict[str, np.ndarray]:
        """What a data loader adds to a sample, without decoding the priors: ``refined_depth`` (H, W) and, where
        the cache holds it, ``refined_uncertainty`` (H, W), both float32 metres."""
        with np.load(self._path(sample_id)) as data:
            out = {"refined_depth": data["depth"].astype(np.float32)}
            if "uncertainty" in data.files:
                out["refined_uncertainty"] = data["uncertainty"].astype(np.float32)
            return out


class RefinedDepthChoice:
    """Several caches of the same frames, each made by other priors with the same global optimization: every read
    draws one of them. A denoiser trained on one priors' refined depth sees each frame with one fixed error and can
    meet it with one learnt shift; across several priors the same frame comes with different errors, and only what
    the frame itself shows (the RGB against the condition) tells them apart. The draw uses torch's generator, which
    Lightning seeds per data-loader worker."""

    def __init__(self, caches: Sequence[RefinedDepthCache]):
        if not caches:
            raise ValueError("RefinedDepthChoice needs at least one refined-depth cache")
        first = caches[0]
        for cache in caches[1:]:
            differing = sorted(
                k
                for k in first.key.keys() | cache.key.keys()
                if k != "priors" and first.key.get(k) != cache.key.get(k)
            )
            if differing:
                raise StaleCacheError(
                    f"{cache.directory}: made with other {', '.join(differing)} than {first.directory}; the caches "
                    "a frame's condition is drawn from may differ in their priors only: rebuild it with transdiff-refine "
                    "and the same settings"
                )
        self.caches = list(caches)

    def conditioning(self, sample_id: str) -> dict[str, np.ndarray]:
        """One cache's :meth:`RefinedDepthCache.conditioning`, drawn at random."""
        index = int(torch.randint(len(self.caches), ())) if len(self.caches) > 1 else 0
        return self.caches[index].conditioning(sample_id)
