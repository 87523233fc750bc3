"""One LightningDataModule over any reader: the reader is a partial that the config names."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import lightning as L
from torch.utils.data import DataLoader, Dataset, Subset

from transdiff.data.augment import BatchAugmentation
from transdiff.data.dataset import FrameDataset
from transdiff.data.refined_cache import RefinedDepthCache, RefinedDepthChoice
from transdiff.data.sample import DEFAULT_IMAGE_SIZE


def frame_range(train_frames: int | Sequence[int] | None) -> range | None:
    """``data.train_frames`` as the frame indices it names: ``N`` the first N, ``[start, stop]`` that range."""
    if train_frames is None:
        return None
    bounds = [0, train_frames] if isinstance(train_frames, int) else list(train_frames)
    whole = all(isinstance(b, int) and not isinstance(b, bool) for b in bounds)
    if len(bounds) != 2 or not whole or not 0 <= bounds[0] < bounds[1]:
        raise ValueError(
            "data.train_frames must be a positive number of frames N (the first N), [start, stop] with "
            f"0 <= start < stop, or null (all of them); got {train_frames}"
        )
    return range(*bounds)


class DepthDataModule(L.LightningDataModule):
    """``dataset(root=..., split=..., image_size=...)`` builds the reader of one split; ``prepare(root)``, when
    given, makes the data first (once, on rank 0), e.g. the toy set of the smoke experiment. ``refined_cache``, a
    folder written by ``transdiff-refine``, adds each sample's initially refined depth (``refined_depth``);
    ``train_refined_caches``, more such folders of the train frames made by other priors: a train frame's condition
    is then drawn from all of them (:class:`~transdiff.data.refined_cache.RefinedDepthChoice`), val and test keep
    ``refined_cache``'s.
    ``train_frames`` trains on part of the train split only (in the reader's order): ``N``, its first N frames (a
    learning curve against the amount of data); ``[start, stop]``, frames ``start..stop-1`` (a stage that must not
    see the frames an earlier stage trained on: the denoiser learns the refined depth's errors on frames the priors
    never saw). Validation and test keep their whole splits."""

    def __init__(
        self,
        dataset: Callable[..., FrameDataset],
        root: str,
        image_size: tuple[int, int] | None = DEFAULT_IMAGE_SIZE,
        batch_size: int = 8,
        eval_batch_size: int | None = None,
        num_workers: int = 2,
        pin_memory: bool = False,
        augment: BatchAugmentation | None = None,
        prepare: Callable[[str], None] | None = None,
        refined_cache: str | None = None,
        train_refined_caches: Sequence[str] = (),
        train_frames: int | Sequence[int] | None = None,
    ):
        super().__init__()
        self.dataset_factory = dataset
        self.root = root
        self.image_size = tuple(image_size) if image_size is not None else None
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size or batch_size
        self.num_workers = num_workers
        self.pin_memory = pin_memory
        self.augment = augment
        self.prepare = prepare
        self.refined_cache = refined_cache
        if train_refined_caches and not refined_cache:
            raise ValueError(
                "data.train_refined_caches adds conditions to those of data.refined_cache, which is not set: set it "
                "to the cache of the priors the model is evaluated with"
            )
        self.train_refined_caches = list(train_refined_caches)
        self.train_frames = frame_range(train_frames)
        self.datasets: dict[str, FrameDataset] = {}

    def split(self, name: str) -> FrameDataset:
        """The reader of a split, built once."""
        if name not in self.datasets:
            dataset = self.dataset_factory(root=self.root, split=name, image_size=self.image_size)
            if self.refined_cache:
                dataset.refined = RefinedDepthCache(self.refined_cache, image_size=self.image_size)
            if name == "train" and self.train_refined_caches:
                extra = [RefinedDepthCache(d, image_size=self.image_size) for d in self.train_refined_caches]
                dataset.refined = RefinedDepthChoice([dataset.refined, *extra])
            self.datasets[name] = dataset
        return self.datasets[name]

    def prepare_data(self) -> None:
        if self.prepare is not None:
            self.prepare(self.root)

    def setup(self, stage: str | None = None) -> None:
        needed = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("test",)}
        for name in needed.get(stage, ("train", "val", "test")):
            self.split(name)

    def training_frames(self) -> Dataset:
        """The train split, or its ``train_frames``."""
        train = self.split("train")
        if self.train_frames is None:
            return train
        if self.train_frames.stop > len(train):
            raise ValueError(
                f"data.train_frames asks for frames up to {self.train_frames.stop} but the train split of "
                f"{self.root} has {len(train)} frames: ask for fewer, or null for all of them"
            )
        return Subset(train, self.train_frames)

    def _loader(self, dataset: Dataset, train: bool) -> DataLoader:
        return DataLoader(
            dataset,
            batch_size=self.batch_size if train else self.eval_batch_size,
            shuffle=train,
            drop_last=train and len(dataset) > self.batch_size,
            num_workers=self.num_workers,
            pin_memory=self.pin_memory,
            persistent_workers=self.num_workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.training_frames(), train=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.split("val"), train=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader(self.split("test"), train=False)

    def predict_dataloader(self) -> DataLoader:
        return self._loader(self.split("test"), train=False)

    def on_after_batch_transfer(self, batch: dict, dataloader_idx: int) -> dict:
        if self.augment is not None and self.trainer is not None and self.trainer.training:
            return self.augment(batch)
        return batch
