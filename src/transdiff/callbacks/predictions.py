"""Every test prediction on disk, so anyone can recompute the metrics without the platform."""

from __future__ import annotations

import csv
from pathlib import Path

import lightning as L
import numpy as np

from transdiff.io import safe_name, write_atomic


class SavePredictions(L.Callback):
    """``<dir>/<sample>.npy``: float32 (H, W) metres at the evaluation resolution, and ``<dir>/index.csv``
    with columns file, sample_id, subset (one ``index-rank<R>.csv`` per process under DDP)."""

    def __init__(self, directory: str):
        super().__init__()
        self.directory = Path(directory)
        self.rows: list[tuple[str, str, str]] = []

    def on_test_start(self, trainer, pl_module):
        self.rows = []

    def on_test_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        depth = outputs["depth"].detach().float().cpu().numpy()
        for i, sample_id in enumerate(batch["sample_id"]):
            name = f"{safe_name(sample_id)}.npy"
            write_atomic(self.directory / name, lambda tmp, d=depth[i, 0]: np.save(tmp, d.astype(np.float32)))
            self.rows.append((name, sample_id, batch["subset"][i]))

    def on_test_end(self, trainer, pl_module):
        index = "index.csv" if trainer.world_size == 1 else f"index-rank{trainer.global_rank}.csv"

        def write(tmp: Path) -> None:
            with open(tmp, "w", newline="") as handle:
                writer = csv.writer(handle)
                writer.writerow(["file", "sample_id", "subset"])
                writer.writerows(self.rows)

        write_atomic(self.directory / index, write)
