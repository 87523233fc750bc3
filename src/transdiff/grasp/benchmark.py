"""``transdiff-grasp`` behind its Hydra entry: compose the benchmark from the config, run its scenes
(:meth:`~transdiff.grasp.rollout.GraspRollout.run`, the one loop), leave ``attempts.csv``, ``rounds.csv``, strips
and ``metrics.json`` in the run directory."""

from __future__ import annotations

import dataclasses
import logging
import typing
from collections.abc import Mapping
from pathlib import Path

import lightning as L

from transdiff.grasp.gripper import GripperConfig
from transdiff.grasp.planner import AntipodalPlanner, GraspNetPlanner, PlannerConfig
from transdiff.grasp.rollout import GraspBenchmarkConfig, GraspRollout
from transdiff.grasp.scenes import GraspSceneConfig
from transdiff.grasp.sources import METHODS, build_source
from transdiff.synth.sensor import SensorConfig

log = logging.getLogger(__name__)

NESTED = {
    "scene": GraspSceneConfig,
    "planner": PlannerConfig,
    "gripper": GripperConfig,
    "sensor": SensorConfig,
}
PLANNERS = ("antipodal", "graspnet")


def _plain(values) -> dict:
    from omegaconf import DictConfig, OmegaConf

    if isinstance(values, DictConfig):
        return OmegaConf.to_container(values, resolve=True)
    return dict(values or {})


def _dataclass(cls, values: Mapping, where: str):
    """``cls(**values)`` with lists turned into the tuples the dataclasses hold, and a clear error for a typo."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; valid keys: {', '.join(sorted(fields))}")
    hints = typing.get_type_hints(cls)
    converted = {}
    for key, value in values.items():
        if isinstance(value, list) and "tuple" in str(hints.get(key, "")):
            value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        converted[key] = value
    return cls(**converted)


def benchmark_config(values: Mapping) -> GraspBenchmarkConfig:
    """A :class:`GraspBenchmarkConfig` from the config's ``benchmark`` node (or any mapping of its fields)."""
    values = _plain(values)
    nested = {
        key: _dataclass(cls, _plain(values.pop(key, None)), f"benchmark.{key}") for key, cls in NESTED.items()
    }
    return _dataclass(GraspBenchmarkConfig, values | nested, "benchmark")


def build_planner(name: str, config: PlannerConfig, checkpoint: str | None = None):
    if name == "antipodal":
        return AntipodalPlanner(config)
    if name == "graspnet":
        return GraspNetPlanner(checkpoint)
    raise ValueError(f"unknown grasp planner {name!r}; choose one of: {', '.join(PLANNERS)}")


def run_from_config(cfg) -> dict[str, float]:
    """The whole benchmark for ``cfg.method``; returns its metrics (also in ``<run>/metrics.json``)."""
    if cfg.method not in METHODS:
        raise ValueError(f"unknown grasp depth method {cfg.method!r}; choose one of: {', '.join(METHODS)}")
    L.seed_everything(cfg.seed, workers=True)
    run_dir = Path(cfg.paths.output_dir)
    benchmark = benchmark_config(cfg.benchmark)
    settings = _plain((cfg.get("sources") or {}).get(cfg.method) or {})
    source = build_source(
        cfg.method,
        checkpoint=settings.get("checkpoint"),
        priors_checkpoint=cfg.checkpoints.get("priors"),
        device=cfg.device,
        steps=settings.get("steps"),
        num_samples=settings.get("num_samples"),
        keep_raw_outside_mask=bool(settings.get("keep_raw_outside_mask", False)),
    )
    planner = build_planner(cfg.planner, benchmark.planner, cfg.get("planner_checkpoint"))
    rollout = GraspRollout(benchmark, run_dir, planner=planner)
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
