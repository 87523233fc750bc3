"""Pictures of the glasses a method got most wrong: where a reader would rather look than read a table."""

from __future__ import annotations

import heapq
import itertools
from pathlib import Path

import lightning as L
import numpy as np
from lightning.pytorch.utilities import rank_zero_only

from transdiff.callbacks.panels import has_depth
from transdiff.metrics.glass import per_glass_errors
from transdiff.visualize import glass_crops_figure, save_figure


class WorstGlasses(L.Callback):
    """Keeps crops (RGB, prediction, ground truth, error) of the ``count`` glasses of largest median error seen in
    the test loop and writes them to ``<run>/worst_glasses.png``."""

    def __init__(self, count: int = 8, margin_px: int = 8):
        super().__init__()
        self.count = count
        self.margin_px = margin_px
        self._kept: list[tuple[float, int, dict]] = []  # a min-heap by error
        self._order = itertools.count()  # ties in error never compare the crops

    def on_test_epoch_start(self, trainer, pl_module):
        self._kept = []

    def on_test_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        if not has_depth(outputs):
            return
        depth = outputs["depth"].detach().cpu()
        gt, ids = batch["gt_depth"].cpu(), batch["glass_ids"].cpu()
        errors, images, glasses = per_glass_errors(depth, gt, ids)
        for error, b, glass in zip(errors.tolist(), images.tolist(), glasses.tolist(), strict=True):
            if len(self._kept) == self.count and error <= self._kept[0][0]:
                continue
            own = (ids[b, 0] == glass).numpy()
            rows, cols = np.nonzero(own)
            m, (h, w) = self.margin_px, own.shape
            window = (slice(max(rows.min() - m, 0), min(rows.max() + m + 1, h)),
                      slice(max(cols.min() - m, 0), min(cols.max() + m + 1, w)))  # fmt: skip
            crop = {
                "rgb": batch["rgb"][b].cpu().permute(1, 2, 0).numpy()[window],
                "pred": depth[b, 0].numpy()[window],
                "gt": gt[b, 0].numpy()[window],
                "glass": own[window],
                "title": f"{batch['sample_id'][b]} #{glass}: {100 * error:.1f} cm",
            }
            entry = (error, next(self._order), crop)
            if len(self._kept) < self.count:
                heapq.heappush(self._kept, entry)
            else:
                heapq.heapreplace(self._kept, entry)

    @rank_zero_only
    def on_test_epoch_end(self, trainer, pl_module):
        if not self._kept:
            return
        crops = [crop for _, _, crop in sorted(self._kept, key=lambda entry: -entry[0])]
        save_figure(glass_crops_figure(crops), Path(trainer.default_root_dir) / "worst_glasses.png")
