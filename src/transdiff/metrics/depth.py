"""Depth-completion metrics of the transparent-object literature (ClearGrasp, TransCG, TransDiff).

Per image over its valid pixels, then the plain mean over images:
RMSE = sqrt(mean((p - g)^2)), REL = mean(|p - g| / g), MAE = mean(|p - g|) (metres), and
delta_t = 100 * mean(max(p / g, g / p) < t) for t in 1.05, 1.10, 1.25.
Two pixel sets: ``transparent`` (g > 0 on the transparent mask, the headline numbers) and ``all`` (every g > 0).
An image with no valid pixel in a set does not count toward that set's mean.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torchmetrics import Metric

METRIC_NAMES = ("rmse", "rel", "mae", "delta1.05", "delta1.10", "delta1.25")
DELTA_THRESHOLDS = (1.05, 1.10, 1.25)
REGIONS = ("transparent", "all")


def check_prediction(pred: torch.Tensor) -> None:
    """A NaN would silently poison every mean it enters."""
    if torch.isnan(pred).any():
        raise ValueError(
            "prediction contains NaN; a depth method must return finite depth (0 where it has none)"
        )


def per_image_metrics(
    pred: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Metrics of each image of a batch.

    pred, gt: (B, 1, H, W) metres; valid: (B, 1, H, W) bool. Returns values (B, 6) in ``METRIC_NAMES`` order and
    ``counted`` (B,) bool, False for images without a valid pixel (their values are 0 and must be ignored).
    """
    check_prediction(pred)
    valid = valid & torch.isfinite(gt) & (gt > 0)
    gt = torch.where(valid, gt, torch.ones_like(gt)).to(torch.float64)
    pred = torch.where(valid, pred, torch.ones_like(pred)).to(torch.float64)
    weight = valid.to(torch.float64).flatten(1)
    count = weight.sum(1)
    safe_count = count.clamp(min=1)
    error = (pred - gt).flatten(1)
    absolute = error.abs()
    positive = pred.clamp(min=0)  # a negative depth is as wrong as no depth: its ratio is infinite
    ratio = torch.maximum(positive / gt, gt / positive).flatten(1)
    values = [
        ((error**2 * weight).sum(1) / safe_count).sqrt(),
        (absolute / gt.flatten(1) * weight).sum(1) / safe_count,
        (absolute * weight).sum(1) / safe_count,
    ]
    values += [100.0 * ((ratio < t).to(torch.float64) * weight).sum(1) / safe_count for t in DELTA_THRESHOLDS]
    return torch.stack(values, dim=1), count > 0


def summarize(values: torch.Tensor, counted: torch.Tensor) -> dict[str, float]:
    """Mean over counted images of (N, 6) per-image values, with the number of images."""
    n = int(counted.sum())
    means = values[counted].mean(0) if n else torch.full((len(METRIC_NAMES),), float("nan"))
    return {name: float(v) for name, v in zip(METRIC_NAMES, means, strict=True)} | {"num_images": n}


def group_column(index: torch.Tensor, group: torch.Tensor | None) -> torch.Tensor:
    """Each image's subset index (B,) long; subset 0 for a batch that names none."""
    group = torch.zeros_like(index) if group is None else group
    return group.reshape(-1).to(torch.long)


def summarize_by_group(
    summarize: Callable[[torch.Tensor, torch.Tensor], dict],
    values: torch.Tensor,
    counted: torch.Tensor,
    group: torch.Tensor,
) -> dict:
    """``{"overall": summarize(every row), "groups": {g: summarize(the rows of subset g)}}``."""
    return {
        "overall": summarize(values, counted),
        "groups": {int(g): summarize(values[group == g], counted[group == g]) for g in torch.unique(group)},
    }


class PerImageRows(Metric):
    """Per-image rows (``values``, ``counted``, ``index`` and any ``extra`` columns) accumulated over a loop.

    Rows are gathered across processes (``cat``) and de-duplicated by dataset index, so a DistributedSampler that
    pads the last batch with repeated samples does not count them twice.
    """

    full_state_update = False

    def __init__(self, extra: tuple[str, ...] = (), **kwargs):
        super().__init__(**kwargs)
        self.columns = ("values", "counted", "index", *extra)
        for name in self.columns:
            self.add_state(name, default=[], dist_reduce_fx="cat")

    def rows(self) -> list[torch.Tensor]:
        """Every column, gathered (a list state before a sync, one tensor after it) and de-duplicated."""
        if isinstance(self.values, list) and not self.values:
            raise RuntimeError(f"{type(self).__name__}.compute() called before any update")
        columns = [
            torch.cat(c) if isinstance(c, list) else c for c in (getattr(self, n) for n in self.columns)
        ]
        index = columns[2]
        order = torch.argsort(index, stable=True)
        first = torch.ones_like(order, dtype=torch.bool)
        first[1:] = index[order][1:] != index[order][:-1]
        return [column[order[first]] for column in columns]


class DepthMetrics(PerImageRows):
    """Accumulates per-image depth metrics over a loop, per pixel region and per dataset subset."""

    def __init__(self, **kwargs):
        super().__init__(extra=("group",), **kwargs)

    def update(
        self,
        pred: torch.Tensor,
        gt: torch.Tensor,
        mask: torch.Tensor,
        index: torch.Tensor,
        group: torch.Tensor | None = None,
    ) -> None:
        if pred.shape != gt.shape or mask.shape != gt.shape:
            raise ValueError(
                f"pred {tuple(pred.shape)}, gt {tuple(gt.shape)} and mask {tuple(mask.shape)} must match"
            )
        results = [
            per_image_metrics(pred, gt, region)
            for region in (mask.bool(), torch.ones_like(mask, dtype=torch.bool))
        ]
        self.values.append(torch.stack([values for values, _ in results], dim=1))  # (B, regions, 6)
        self.counted.append(torch.stack([counted for _, counted in results], dim=1))  # (B, regions)
        self.index.append(index.reshape(-1).to(torch.long))
        self.group.append(group_column(index, group))

    def compute(self) -> dict:
        """``{"transparent": {"overall": {...}, "groups": {g: {...}}}, "all": {...}}`` with floats."""
        values, counted, _, group = self.rows()
        return {
            region: summarize_by_group(summarize, values[:, r], counted[:, r], group)
            for r, region in enumerate(REGIONS)
        }
