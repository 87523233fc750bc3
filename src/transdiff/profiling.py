"""Wall time per stage of the code that runs while a :class:`StageTimer` is active; nothing when none is.

The models mark their stages (``with stage("priors"): ...``); ``make bench`` activates a timer around a frame
and reads the stages it recorded::

    with StageTimer() as timer:
        pipeline(batch)
    timer.records  # {"priors": [0.05], "global optimization": [0.2], "denoiser step": [0.02, ...], ...}

A stage entered several times (a denoiser step per DDIM step) records one duration each time. On a GPU the
device is synchronised at both ends of a stage, so its time holds the kernels it queued.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from contextvars import ContextVar
from time import perf_counter
from typing import TypeVar

import torch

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
