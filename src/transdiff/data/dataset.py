"""The base of every dataset reader: a list of frames, read on demand and resized to the working resolution."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from transdiff.data.sample import DEFAULT_IMAGE_SIZE, DepthSample, resize_sample
from transdiff.io import DataFormatError


def spread_indices(count: int, total: int) -> list[int]:
    """``count`` indices spread evenly over ``total`` items (first and last included): frames from every subset
    of a split, not the first subset only."""
    return sorted({int(i) for i in np.linspace(0, total - 1, min(count, total))})


SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class Frame:
    """Where one sample lives on disk; ``files`` maps a role (rgb, raw_depth, ...) to its path."""

    sample_id: str
    subset: str
    files: dict[str, Path]
    extra: dict = field(default_factory=dict)


class FrameDataset(Dataset):
    """Readers list their frames once (cheap) and decode one in ``read_frame`` (when it is asked for)."""

    name = "dataset"

    def __init__(self, root: str | Path, split: str, image_size: tuple[int, int] | None = DEFAULT_IMAGE_SIZE):
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        self.root = Path(root).expanduser()
        if not self.root.is_dir():
            raise DataFormatError(
                f"{self.root}: {self.name} data root does not exist; download the dataset there or pass data.root=<dir>"
            )
        self.split = split
        self.image_size = tuple(image_size) if image_size is not None else None
        self.frames: list[Frame] = self.list_frames()
        if not self.frames:
            raise DataFormatError(
                f"{self.root}: no {split} samples of {self.name} found ({self.layout_hint()})"
            )
        self.subsets: list[str] = sorted({frame.subset for frame in self.frames})
        self._subset_index = {name: i for i, name in enumerate(self.subsets)}
        #: the initially refined depth of each sample, added as ``refined_depth``: a
        #: :class:`~transdiff.data.refined_cache.RefinedDepthCache` (its ``depth(sample_id)``), set by the data module
        self.refined = None

    def list_frames(self) -> list[Frame]:
        raise NotImplementedError

    def read_frame(self, frame: Frame) -> DepthSample:
        raise NotImplementedError

    def read_rgbd(self, frame: Frame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What the camera gave, without the ground truth (a user's capture in the layout has none): RGB
        (H, W, 3) in [0, 1], raw depth (H, W) metres (0 = missing), K (3, 3) of this image size."""
        raise NotImplementedError(f"{self.name} frames cannot be read without their ground truth")

    def layout_hint(self) -> str:
        """One line that says what the reader expected to find under the root."""
        raise NotImplementedError

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> DepthSample:
        frame = self.frames[index]
        sample = resize_sample(self.read_frame(frame), self.image_size)
        sample["index"] = index
        sample["subset_index"] = self._subset_index[frame.subset]
        if self.refined is not None:
            for key, value in self.refined.conditioning(frame.sample_id).items():
                sample[key] = torch.from_numpy(value)[None]
        return sample
