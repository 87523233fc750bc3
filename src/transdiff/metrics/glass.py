"""Depth error per glass object: what a grasp planner meets, one object at a time.

Pixel means hide the failure that matters for grasping: a few glasses placed 5 cm off while the rest are exact
give a fair RMSE and a hand that misses those glasses. So each glass (one object id of ``glass_ids``) gets its own
median absolute error over its pixels with ground truth, and a loop reports, over every glass it saw, the median of
those medians and the share of glasses within 1, 2 and 5 cm (and worse than 5 cm).

Glass ids come from the data: instance ids where a dataset has them (our synthetic set), the connected components
of the transparent mask otherwise (:func:`transdiff.data.sample.label_glasses`, the ``glass_ids`` of a sample). Glasses with fewer than ``MIN_GLASS_PIXELS`` pixels with
ground truth (a sliver at the image edge, a glass hidden behind another) are not counted.
"""

from __future__ import annotations

import torch

from transdiff.metrics.depth import PerImageRows, check_prediction, group_column, summarize_by_group

MIN_GLASS_PIXELS = 20
#: Thresholds (metres) of the "share of glasses within" figures; 1 cm is about what an antipodal grasp tolerates.
GLASS_THRESHOLDS_M = (0.01, 0.02, 0.05)
GLASS_NAMES = ("median_error", "under_1cm", "under_2cm", "under_5cm", "over_5cm")
#: Logged names are ``<stage>/glass/<name>``, kept apart from the depth metrics' names.
LOG_GROUP = "glass"
#: Rows are keyed by ``image index * ID_STRIDE + glass id``, unique per glass across the loop.
ID_STRIDE = 1 << 16


def per_glass_errors(
    pred: torch.Tensor, gt: torch.Tensor, glass_ids: torch.Tensor, signed: bool = False
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Median |pred - gt| of every glass of every image of a batch (``signed``: median pred - gt, positive where
    the glass is placed too far).

    pred, gt: (B, 1, H, W) metres; glass_ids: (B, 1, H, W) integers, 0 = no glass. Returns ``errors`` (G,) float64
    metres, ``image`` (G,) the batch position of each glass and ``glass`` (G,) its id, for the G glasses with at
    least ``MIN_GLASS_PIXELS`` pixels with ground truth.
    """
    if not pred.shape == gt.shape == glass_ids.shape:
        raise ValueError(
            f"pred {tuple(pred.shape)}, gt {tuple(gt.shape)} and glass ids {tuple(glass_ids.shape)} must match"
        )
    check_prediction(pred)
    errors, images, glasses = [], [], []
    for b in range(pred.shape[0]):
        valid = torch.isfinite(gt[b]) & (gt[b] > 0) & (glass_ids[b] > 0)
        error = pred[b][valid].to(torch.float64) - gt[b][valid].to(torch.float64)
        error = error if signed else error.abs()
        ids = glass_ids[b][valid].to(torch.long)
        for glass in torch.unique(ids):
            own = error[ids == glass]
            if own.numel() >= MIN_GLASS_PIXELS:
                errors.append(torch.quantile(own, 0.5))
                images.append(b)
                glasses.append(int(glass))
    as_long = lambda values: torch.tensor(values, dtype=torch.long)  # noqa: E731
    if not errors:
        return torch.zeros(0, dtype=torch.float64), as_long([]), as_long([])
    return torch.stack(errors), as_long(images), as_long(glasses)


def summarize_glasses(values: torch.Tensor, counted: torch.Tensor) -> dict[str, float]:
    """Median of per-glass errors (N, 1) and the share (%) of glasses within each threshold, with their count."""
    errors = values[counted][:, 0]
    n = int(errors.numel())
    if n == 0:
        return dict.fromkeys(GLASS_NAMES, float("nan")) | {"num_glasses": 0}
    within = [100.0 * float((errors <= t).to(torch.float64).mean()) for t in GLASS_THRESHOLDS_M]
    return dict(
        zip(GLASS_NAMES, (float(torch.quantile(errors, 0.5)), *within, 100.0 - within[-1]), strict=True)
    ) | {"num_glasses": n}


class GlassMetrics(PerImageRows):
    """Accumulates per-glass errors over a loop, per dataset subset; ``worst(k)`` names the worst glasses."""

    def __init__(self, **kwargs):
        super().__init__(extra=("group",), **kwargs)

    def update(
        self,
        pred: torch.Tensor,
        gt: torch.Tensor,
        glass_ids: torch.Tensor,
        index: torch.Tensor,
        group: torch.Tensor | None = None,
    ) -> None:
        errors, image, glass = per_glass_errors(pred, gt, glass_ids)
        index = index.reshape(-1).to(torch.long).cpu()
        self.values.append(errors[:, None].to(self.device))
        self.counted.append(torch.ones(errors.shape, dtype=torch.bool, device=self.device))
        self.index.append((index[image] * ID_STRIDE + glass).to(self.device))
        self.group.append(group_column(index, group).cpu()[image].to(self.device))

    def compute(self) -> dict:
        """``{"overall": {...}, "groups": {g: {...}}}`` with floats (``num_glasses`` an int)."""
        values, counted, _, group = self.rows()
        return summarize_by_group(summarize_glasses, values, counted, group)

    def worst(self, k: int) -> list[tuple[int, int, float]]:
        """The ``k`` glasses of largest error as ``(dataset index, glass id, error in metres)``, worst first."""
        values, _, key, _ = self.rows()
        order = torch.argsort(values[:, 0], descending=True)[:k]
        return [(int(key[i]) // ID_STRIDE, int(key[i]) % ID_STRIDE, float(values[i, 0])) for i in order]
