"""Grasping during training: every ``every_n_epochs`` validation epochs, on rank 0, a few fixed scenes of the
grasp benchmark with the model being trained (``GraspRollout.run``, the benchmark's one loop), logged as
``grasp/sr``, ``grasp/dr``, ..., as diffusion_policy's env runners do."""

from __future__ import annotations

import logging
import math

import lightning as L
import torch

from transdiff.grasp.benchmark import benchmark_config
from transdiff.grasp.rollout import GraspBenchmarkConfig, GraspRollout
from transdiff.grasp.sources import as_source

log = logging.getLogger(__name__)


class GraspRolloutCallback(L.Callback):
    """Every ``every_n_epochs`` validation epochs (not the sanity check), on rank 0: the first ``num_scenes``
    scenes of a small grasp benchmark with the model being trained; logs ``grasp/<metric>`` (sr, dr, first-grasp
    success). ``benchmark`` holds :class:`GraspBenchmarkConfig` fields (a dict from the config is fine); a TransDiff
    model runs through :class:`~transdiff.pipeline.TransDiffPipeline` with the ``pipeline`` settings (fields of
    :class:`~transdiff.pipeline.PipelineSettings`; unset: its defaults), as the grasp benchmark runs a checkpoint."""

    def __init__(
        self,
        every_n_epochs: int = 5,
        num_scenes: int = 3,
        benchmark: GraspBenchmarkConfig | dict | None = None,
        out_dir: str | None = None,
        metrics: tuple[str, ...] = ("sr", "dr", "first_grasp_sr", "attempts"),
        pipeline: dict | None = None,
    ):
        super().__init__()
        if isinstance(benchmark, dict) or benchmark is None:
            benchmark = benchmark_config(benchmark or {})
        self.config = benchmark
        self.every_n_epochs, self.num_scenes = every_n_epochs, num_scenes
        self.out_dir, self.metrics = out_dir, tuple(metrics)
        self.last: dict[str, float] = {}
        self.pipeline_options = dict(pipeline or {})

    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking or (trainer.current_epoch + 1) % self.every_n_epochs:
            return
        if trainer.is_global_zero:
            self.last = self.run(pl_module.model, epoch=trainer.current_epoch)
            for name in self.metrics:
                value = self.last.get(name, float("nan"))
                if not math.isnan(value):
                    pl_module.log(f"grasp/{name}", float(value), rank_zero_only=True, batch_size=1)

    def run(self, pipeline, epoch: int | None = None) -> dict[str, float]:
        """The rollout interface: a few scenes with ``pipeline`` (a model, a TransDiff pipeline or a source)."""
        out_dir = None if self.out_dir is None else f"{self.out_dir}/epoch{epoch or 0:03d}"
        rollout = GraspRollout(self.config, out_dir)
        source = as_source(pipeline, pipeline_options=self.pipeline_options)
        with torch.no_grad():
            summary = rollout.run(source, scene_indices=list(range(self.num_scenes)), progress=False)
        log.info(
            "grasp rollout (%d scenes): %s", self.num_scenes, {k: round(v, 3) for k, v in summary.items()}
        )
        return summary
