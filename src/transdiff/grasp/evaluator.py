"""Lightning around the grasp benchmark.

- :class:`GraspEvaluator`: a LightningModule whose test loop runs the scenes (one scene per test step) with a
  depth source and logs ``grasp/sr``, ``grasp/dr``, ... at the end; ``transdiff-grasp`` runs it with
  ``trainer.test``.
- :class:`GraspRolloutCallback`: every ``every_n_epochs`` validation epochs of a training, on rank 0, runs a few
  fixed scenes with the model being trained (the rollout interface, ``GraspRollout.run(pipeline)``) and logs
  ``grasp/sr`` and ``grasp/dr``, as diffusion_policy's env runners do.
"""

from __future__ import annotations

import logging
import math
import time

import lightning as L
import torch
from torch.utils.data import DataLoader, Dataset

from transdiff.grasp.rollout import GraspBenchmarkConfig, GraspRollout
from transdiff.grasp.sources import DepthSource, as_source

log = logging.getLogger(__name__)


class SceneIndices(Dataset):
    """Scene indices as a dataset (a test 'batch' is one scene index)."""

    def __init__(self, indices: list[int]):
        self.indices = list(indices)

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, position: int) -> int:
        return self.indices[position]


def scene_loader(indices: list[int]) -> DataLoader:
    return DataLoader(SceneIndices(indices), batch_size=None, shuffle=False, num_workers=0)


class GraspEvaluator(L.LightningModule):
    """Runs ``rollout``'s scenes with ``source`` in Lightning's test loop; ``self.rows`` / ``self.rounds`` hold
    the attempt log afterwards and ``self.summary`` the metrics."""

    def __init__(self, rollout: GraspRollout, source, scene_indices: list[int] | None = None):
        super().__init__()
        self.rollout = rollout
        self.source: DepthSource = as_source(source)
        self.scene_indices = (
            list(range(rollout.config.num_scenes)) if scene_indices is None else list(scene_indices)
        )
        self.rows: list[dict] = []
        self.rounds: list[dict] = []
        self.summary: dict[str, float] = {}

    def test_dataloader(self) -> DataLoader:
        return scene_loader(self.scene_indices)

    def on_test_epoch_start(self) -> None:
        self.rows, self.rounds = [], []
        self.started = time.perf_counter()

    def test_step(self, index, batch_idx: int) -> dict:
        index = int(index)
        result = self.rollout.run_scene(
            index, self.source, keep_frames=batch_idx < self.rollout.config.strip_scenes
        )
        self.rows += result.rows
        self.rounds.append(result.info)
        if self.rollout.out_dir is not None:
            self.rollout.write_logs(self.rows, self.rounds)
            if result.frames:
                self.rollout.write_strip(result)
        successes = sum(r["success"] for r in result.rows)
        return {"attempts": len(result.rows), "successes": successes, "removed": result.info["removed"]}

    def on_test_epoch_end(self) -> None:
        self.summary = self.rollout.summarize(self.rows, self.rounds)
        self.summary["seconds"] = (
            time.perf_counter() - self.started
        )  # wall time of the scenes, as rollout.run
        self.log_dict(
            {f"grasp/{k}": float(v) for k, v in self.summary.items() if not math.isnan(v)},
            batch_size=1,
        )
        if self.rollout.out_dir is not None:
            self.rollout.write_metrics(self.source.name, self.summary)

    def configure_optimizers(self):
        return None


class GraspRolloutCallback(L.Callback):
    """Every ``every_n_epochs`` validation epochs (not the sanity check), on rank 0: the first ``num_scenes``
    scenes of a small grasp benchmark with the model being trained; logs ``grasp/<metric>`` (sr, dr, first-grasp
    success). ``benchmark`` holds :class:`GraspBenchmarkConfig` fields (a dict from the config is fine)."""

    def __init__(
        self,
        every_n_epochs: int = 5,
        num_scenes: int = 3,
        benchmark: GraspBenchmarkConfig | dict | None = None,
        out_dir: str | None = None,
        metrics: tuple[str, ...] = ("sr", "dr", "first_grasp_sr", "attempts"),
    ):
        super().__init__()
        if isinstance(benchmark, dict) or benchmark is None:
            from transdiff.grasp.benchmark import benchmark_config

            benchmark = benchmark_config(benchmark or {})
        self.config = benchmark
        self.every_n_epochs, self.num_scenes = every_n_epochs, num_scenes
        self.out_dir, self.metrics = out_dir, tuple(metrics)
        self.last: dict[str, float] = {}

    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking or (trainer.current_epoch + 1) % self.every_n_epochs:
            return
        if trainer.is_global_zero:
            self.last = self.run(pl_module, epoch=trainer.current_epoch)
            for name in self.metrics:
                value = self.last.get(name, float("nan"))
                if not math.isnan(value):
                    pl_module.log(f"grasp/{name}", float(value), rank_zero_only=True, batch_size=1)

    def run(self, pipeline, epoch: int | None = None) -> dict[str, float]:
        """The rollout interface: a few scenes with ``pipeline`` (a model, a TransDiff pipeline or a source)."""
        out_dir = None if self.out_dir is None else f"{self.out_dir}/epoch{epoch or 0:03d}"
        rollout = GraspRollout(self.config, out_dir)
        with torch.no_grad():
            summary = rollout.run(pipeline, scene_indices=list(range(self.num_scenes)), progress=False)
        log.info(
            "grasp rollout (%d scenes): %s", self.num_scenes, {k: round(v, 3) for k, v in summary.items()}
        )
        return summary
