"""Crash rehearsal: kill the process hard at a given step, to prove that a run resumes where it stopped."""

from __future__ import annotations

import os
import signal

import lightning as L


class KillAtStep(L.Callback):
    """SIGKILLs its own process when ``global_step`` reaches ``step``: no cleanup, as a power cut or an OOM kill."""

    def __init__(self, step: int):
        super().__init__()
        self.step = step

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.global_step >= self.step:
            os.kill(os.getpid(), signal.SIGKILL)
