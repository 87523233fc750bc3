"""``transdiff-grasp`` behind its Hydra entry: compose the benchmark from the config, run its scenes
(:meth:`~transdiff.grasp.rollout.GraspRollout.run`, the one loop), leave ``attempts.csv``, ``rounds.csv``, strips
and ``metrics.json`` in the run directory."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path

import lightning as L

from transdiff.configs import plain, to_dataclass
from transdiff.grasp.planner import AntipodalPlanner
from transdiff.grasp.rollout import GraspBenchmarkConfig, GraspRollout
from transdiff.grasp.sources import METHODS, build_source
from transdiff.pipeline import PipelineSettings

log = logging.getLogger(__name__)


def benchmark_config(values: Mapping) -> GraspBenchmarkConfig:
    """A :class:`GraspBenchmarkConfig` from the config's ``benchmark`` node (or any mapping of its fields)."""
    return to_dataclass(GraspBenchmarkConfig, values, "benchmark")


def run_from_config(cfg) -> dict[str, float]:
    """The whole benchmark for ``cfg.method``; returns its metrics (also in ``<run>/metrics.json``)."""
    if cfg.method not in METHODS:
        raise ValueError(f"unknown grasp depth method {cfg.method!r}; choose one of: {', '.join(METHODS)}")
    L.seed_everything(cfg.seed, workers=True)
    run_dir = Path(cfg.paths.output_dir)
    benchmark = benchmark_config(cfg.benchmark)
    settings = plain((cfg.get("sources") or {}).get(cfg.method) or {})
    checkpoint = settings.pop("checkpoint", None)
    where = f"sources.{cfg.method}"
    pipeline_options = None
    if cfg.method == "transdiff":
        PipelineSettings.from_mapping(
            {k: v for k, v in settings.items() if v is not None}, where
        )  # refuse typos
        pipeline_options = settings
    elif settings:
        raise ValueError(f"{where}: unknown key(s) {sorted(settings)}; this method takes only a checkpoint")
    source = build_source(
        cfg.method,
        checkpoint=checkpoint,
        priors_checkpoint=cfg.checkpoints.get("priors"),
        device=cfg.device,
        pipeline_options=pipeline_options,
    )
    rollout = GraspRollout(benchmark, run_dir, planner=AntipodalPlanner(benchmark.planner))
    indices = list(cfg.scenes) if cfg.get("scenes") is not None else None
    summary = rollout.run(source, indices)
    log.info(
        "%s: SR %.1f%%, DR %.1f%% over %d scenes (%d attempts) -> %s",
        cfg.method,
        100 * summary["sr"],
        100 * summary["dr"],
        int(summary["rounds"]),
        int(summary["attempts"]),
        run_dir,
    )
    return summary
