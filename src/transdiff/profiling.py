"""Wall time per stage of the code that runs while a :class:`StageTimer` is active; nothing when none is.

The models mark their stages (``with stage("priors"): ...``); ``make bench`` activates a timer around a frame
and reads the stages it recorded::

    with StageTimer() as timer:
        pipeline(batch)
    timer.records  # {"priors": [0.05], "global optimization": [0.2], "denoiser step": [0.02, ...], ...}

A stage entered several times (a denoiser step per DDIM step) records one duration each time. On a GPU the
device is synchronised at both ends of a stage, so its time holds the kernels it queued. :func:`measure` times
whole frames of a pipeline that way, with the peak memory of each.
"""

from __future__ import annotations

import re
import resource
import statistics
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext, suppress
from contextvars import ContextVar
from dataclasses import dataclass
from pathlib import Path
from time import perf_counter
from typing import Protocol, TypeVar

import numpy as np
import torch

#: the stages of a frame in the order it runs them (the models mark them); the rest of a frame is resizing,
#: copies and noise
STAGES = ("priors", "global optimization", "condition", "diffusion", "decode")

_active: ContextVar[StageTimer | None] = ContextVar("transdiff_stage_timer", default=None)
F = TypeVar("F", bound=Callable)


def _synchronize() -> None:
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        torch.cuda.synchronize()


class StageTimer:
    """Collects ``records``: stage name -> the seconds of each time it ran, in order. Timers nest: the
    innermost active one records."""

    def __init__(self):
        self.records: dict[str, list[float]] = {}
        self._token = None

    def __enter__(self) -> StageTimer:
        self._token = _active.set(self)
        return self

    def __exit__(self, *exc) -> None:
        _active.reset(self._token)

    @contextmanager
    def _stage(self, name: str) -> Iterator[None]:
        _synchronize()
        start = perf_counter()
        try:
            yield
        finally:
            _synchronize()
            self.records.setdefault(name, []).append(perf_counter() - start)


def stage(name: str):
    """A context that times its block as ``name`` in the active timer (a no-op context without one)."""
    timer = _active.get()
    return nullcontext() if timer is None else timer._stage(name)


def timed(name: str, function: F) -> F:
    """``function`` with every call timed as ``name`` when a timer is active now; ``function`` itself if not."""
    timer = _active.get()
    if timer is None:
        return function

    def wrapper(*args, **kwargs):
        with timer._stage(name):
            return function(*args, **kwargs)

    return wrapper


def reset_peak_memory(device: torch.device) -> None:
    """Start a new peak: Linux resets a process's VmHWM through clear_refs (elsewhere the peak stays the
    process's own since it started)."""
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    with suppress(OSError):
        Path("/proc/self/clear_refs").write_text("5")


def peak_memory_mb(device: torch.device) -> dict[str, float]:
    """Peak resident memory of the process since the last reset (and of tensors on the GPU), MB."""
    try:
        rss = int(re.search(r"VmHWM:\s+(\d+) kB", Path("/proc/self/status").read_text()).group(1)) * 1024
    except (OSError, AttributeError):
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * (1 if sys.platform == "darwin" else 1024)
    peak = {"rss": rss / 1e6}
    if device.type == "cuda":
        peak["gpu"] = torch.cuda.max_memory_allocated(device) / 1e6
    return peak


class FramePipeline(Protocol):
    """What :func:`measure` times: :class:`transdiff.pipeline.TransDiffPipeline`."""

    device: torch.device

    def with_settings(self, **options) -> FramePipeline: ...

    def __call__(
        self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, *, image_size: tuple[int, int] | None = None
    ) -> dict: ...


@dataclass
class Measurement:
    """Medians over the repeats: ``seconds`` per stage (and ``total``: the model, ``frame``: the whole call),
    ``step_seconds`` per DDIM step in order, peak memory in MB."""

    size: tuple[int, int]
    num_inference_steps: int
    num_samples: int
    seconds: dict[str, float]
    step_seconds: list[float]
    memory_mb: dict[str, float]

    @property
    def label(self) -> str:
        steps, chains = self.num_inference_steps, self.num_samples
        return f"{steps}" if chains == 1 else f"{steps}x{chains}"


def measure(
    pipeline: FramePipeline,
    frame: tuple,
    size: tuple[int, int],
    num_inference_steps: int,
    num_samples: int,
    repeats: int,
) -> Measurement:
    """Time ``repeats`` frames (``(rgb, depth, K)``, after one warm-up) through the pipeline at ``size`` (H, W),
    with ``num_inference_steps`` DDIM steps in ``num_samples`` chains; checks that the denoiser ran that often."""
    steps = num_inference_steps
    pipeline = pipeline.with_settings(num_inference_steps=steps, num_samples=num_samples)
    records, memory = [], []
    for repeat in range(repeats + 1):
        reset_peak_memory(pipeline.device)
        with StageTimer() as timer, stage("frame"):
            pipeline(*frame, image_size=size)
        if repeat:
            records.append(timer.records)
            memory.append(peak_memory_mb(pipeline.device))
    if any(len(r["denoiser step"]) != steps for r in records):
        raise AssertionError(f"the denoiser ran another number of times than {steps} steps")
    names = [n for n in (*STAGES, "total", "frame") if n in records[0]]
    return Measurement(
        size=size,
        num_inference_steps=steps,
        num_samples=num_samples,
        seconds={n: statistics.median(sum(r[n]) for r in records) for n in names},
        step_seconds=[statistics.median(r["denoiser step"][i] for r in records) for i in range(steps)],
        memory_mb={k: statistics.median(m[k] for m in memory) for k in memory[0]},
    )


@dataclass(frozen=True)
class TimingTargets:
    """Limits a benchmark checks its :class:`Measurement` s against, at one image ``size`` (H, W)."""

    size: tuple[int, int]
    #: seconds per whole frame, by DDIM steps
    seconds: dict[int, float]
    #: peak resident memory of any configuration at ``size``
    memory_mb: float
