"""Wall time per stage of the code that runs while a :class:`StageTimer` is active; nothing when none is.

The models mark their stages (``with stage("priors"): ...``); ``make bench`` activates a timer around a frame
and reads the stages it recorded::

    with StageTimer() as timer:
        pipeline(batch)
    timer.records  # {"priors": [0.05], "global optimization": [0.2], "denoiser step": [0.02, ...], ...}

A stage entered several times (a denoiser step per DDIM step) records one duration each time. On a GPU the
device is synchronised at both ends of a stage, so its time holds the kernels it queued. :func:`measure` times
whole frames of a pipeline that way, with the peak memory of each, and counts the floating-point operations of
each stage of one more frame (:class:`StageFlops`): against this machine's dense throughput
(:func:`matmul_gflops`) they say how far each stage is from what the CPU can do.
"""

from __future__ import annotations

import re
import resource
import statistics
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext, suppress
from contextvars import ContextVar
from dataclasses import dataclass, field
from pathlib import Path
from time import perf_counter
from typing import Protocol, TypeVar

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode, sdpa_flop_count

#: the stages of a frame in the order it runs them (the models mark them); the rest of a frame is resizing,
#: copies and noise
STAGES = ("priors", "global optimization", "condition", "diffusion", "decode")

_active: ContextVar[StageTimer | None] = ContextVar("transdiff_stage_timer", default=None)
F = TypeVar("F", bound=Callable)


def _synchronize() -> None:
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        torch.cuda.synchronize()


class _StageRecorder:
    """Collects ``records``: stage name -> one figure of each time the stage ran, in order. Recorders nest:
    the innermost active one records."""

    def __init__(self):
        self.records: dict[str, list[float]] = {}
        self._token = None

    def __enter__(self):
        self._token = _active.set(self)
        return self

    def __exit__(self, *exc) -> None:
        _active.reset(self._token)

    def _stage(self, name: str):
        raise NotImplementedError


class StageTimer(_StageRecorder):
    """The seconds of each stage."""

    @contextmanager
    def _stage(self, name: str) -> Iterator[None]:
        _synchronize()
        start = perf_counter()
        try:
            yield
        finally:
            _synchronize()
            self.records.setdefault(name, []).append(perf_counter() - start)


def _cpu_attention_flops(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
    return sdpa_flop_count(query_shape, key_shape, value_shape)


#: torch's flop counter knows the GPU kernels of fused attention, not the CPU's: the same count for it
_CPU_FLOP_FORMULAS = {torch.ops.aten._scaled_dot_product_flash_attention_for_cpu: _cpu_attention_flops}


class StageFlops(_StageRecorder):
    """The floating-point operations of each stage (torch's ``FlopCounterMode``: convolutions, matrix products,
    attention; an elementwise operation or the sparse solver of the global optimization counts none). Counting
    slows the operations: time with :class:`StageTimer`, count in another run."""

    @contextmanager
    def _stage(self, name: str) -> Iterator[None]:
        with FlopCounterMode(display=False, custom_mapping=_CPU_FLOP_FORMULAS) as counter:
            yield
        self.records.setdefault(name, []).append(float(counter.get_total_flops()))


def matmul_gflops(size: int = 2048, repeats: int = 5) -> float:
    """This machine's dense float32 throughput at torch's threads now, GFLOP/s: the median of ``repeats``
    products of two ``size`` x ``size`` matrices after a warm-up (a bound no convolution of the models beats)."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b
    seconds = []
    for _ in range(repeats):
        start = perf_counter()
        a @ b
        seconds.append(perf_counter() - start)
    return 2 * size**3 / statistics.median(seconds) / 1e9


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
    ``step_seconds`` per DDIM step in order, peak memory in MB; ``gflop``: the floating-point operations of
    each stage of one frame (:class:`StageFlops`; ``denoiser step``: one step's)."""

    size: tuple[int, int]
    num_inference_steps: int
    num_samples: int
    seconds: dict[str, float]
    step_seconds: list[float]
    memory_mb: dict[str, float]
    gflop: dict[str, float] = field(default_factory=dict)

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
    with ``num_inference_steps`` DDIM steps in ``num_samples`` chains, then count the operations of one more;
    checks that the denoiser ran that often."""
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
    with StageFlops() as counted, stage("frame"):
        pipeline(*frame, image_size=size)
    if any(len(r["denoiser step"]) != steps for r in [*records, counted.records]):
        raise AssertionError(f"the denoiser ran another number of times than {steps} steps")
    names = [n for n in (*STAGES, "total", "frame") if n in records[0]]
    flops = {n: sum(v) for n, v in counted.records.items()} | {
        "denoiser step": statistics.median(counted.records["denoiser step"])
    }
    return Measurement(
        size=size,
        num_inference_steps=steps,
        num_samples=num_samples,
        seconds={n: statistics.median(sum(r[n]) for r in records) for n in names},
        step_seconds=[statistics.median(r["denoiser step"][i] for r in records) for i in range(steps)],
        memory_mb={k: statistics.median(m[k] for m in memory) for k in memory[0]},
        gflop={n: value / 1e9 for n, value in flops.items()},
    )


@dataclass
class OperationProfile:
    """Where one frame's time goes by torch operation: ``operations`` (name, calls, seconds of its own, i.e.
    without the operations it called) costliest first, and the frame's ``seconds`` (the rest is outside torch:
    the global optimization's sparse solve, Python)."""

    operations: list[tuple[str, int, float]]
    seconds: float


def profile_operations(pipeline: FramePipeline, frame: tuple, size: tuple[int, int]) -> OperationProfile:
    """Profile one frame (after a warm-up) through ``pipeline`` at ``size`` with torch's profiler."""
    from torch.profiler import ProfilerActivity, profile

    pipeline(*frame, image_size=size)
    with profile(activities=[ProfilerActivity.CPU]) as profiler:
        start = perf_counter()
        pipeline(*frame, image_size=size)
        seconds = perf_counter() - start
    operations = [
        (event.key, event.count, event.self_cpu_time_total / 1e6)
        for event in profiler.key_averages()
        if event.self_cpu_time_total > 0
    ]
    return OperationProfile(sorted(operations, key=lambda op: -op[2]), seconds)


@dataclass(frozen=True)
class FrameTarget:
    """A limit on the seconds of a whole frame at ``size`` (H, W) with ``num_inference_steps`` DDIM steps in
    ``num_samples`` chains, on a test render or (``real``) on the real fixture frame; ``source``: who set it."""

    size: tuple[int, int]
    num_inference_steps: int
    num_samples: int
    seconds: float
    source: str
    real: bool = False

    def matches(self, measurement: Measurement) -> bool:
        return (measurement.size, measurement.num_inference_steps, measurement.num_samples) == (
            self.size,
            self.num_inference_steps,
            self.num_samples,
        )


@dataclass(frozen=True)
class TimingTargets:
    """Limits a benchmark checks its :class:`Measurement` s against: seconds per frame, and the peak resident
    memory of every configuration at ``memory_size`` (H, W)."""

    frames: tuple[FrameTarget, ...]
    memory_size: tuple[int, int]
    memory_mb: float
