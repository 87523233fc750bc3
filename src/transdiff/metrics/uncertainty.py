"""How well a method's per-pixel uncertainty points at its errors: sparsification curves and AUSE.

Per image over its valid pixels (ground truth > 0 on the transparent mask, the depth metrics' headline set):
the sparsification curve is the RMSE of the pixels left after removing the fraction f with the highest
uncertainty, for f in ``SPARSIFICATION_FRACTIONS`` = 0, 0.05, ..., 0.95 (20 points; floor(f N) of N pixels go);
the oracle curve removes the pixels of highest true absolute error instead, the best any uncertainty can do.
AUSE = mean over the grid of (curve - oracle curve): the area under the sparsification error divided by the
grid's span, so it is in metres, and 0 when the uncertainty orders the pixels as their errors do.

A random ordering leaves a uniform sample of the squared errors, whose expected mean is the full MSE at every
fraction: its curve is flat at the full RMSE, and ``ause_rmse_random`` (mean of full RMSE - oracle curve) is the
reference an uninformative uncertainty reaches. ``ause_ratio`` = ause_rmse / ause_rmse_random of the means over
images (below 1: the uncertainty knows where the errors are; a per-image ratio would blow up on images
predicted almost exactly).

Images with fewer than ``MIN_PIXELS`` valid pixels, too few for a curve, are not counted; the result is the
plain mean over counted images, as for the depth metrics.
"""

from __future__ import annotations

import torch

from transdiff.metrics.depth import PerImageRows, check_prediction, group_column, summarize_by_group

SPARSIFICATION_STEPS = 20
SPARSIFICATION_FRACTIONS = tuple(k / SPARSIFICATION_STEPS for k in range(SPARSIFICATION_STEPS))
MIN_PIXELS = 20
UNCERTAINTY_NAMES = ("ause_rmse", "ause_rmse_random", "ause_ratio")
#: Logged names are ``<stage>/uncertainty/<name>``, kept apart from the depth metrics' names.
LOG_GROUP = "uncertainty"


def sparsification_curve(error: torch.Tensor, order_by: torch.Tensor) -> torch.Tensor:
    """RMSE of the pixels left after removing, at each of ``SPARSIFICATION_FRACTIONS``, those with the highest
    ``order_by``.

    error, order_by: (N,) over one image's valid pixels. Returns (20,) float64. Ties go in pixel order (stable
    sort), so the curve is deterministic.
    """
    n = error.numel()
    if n == 0 or order_by.shape != error.shape:
        raise ValueError(
            f"error {tuple(error.shape)} and order_by {tuple(order_by.shape)}: need N > 0 of each"
        )
    order = torch.argsort(order_by, descending=True, stable=True)
    squared = error.to(torch.float64)[order] ** 2
    left = squared.flip(0).cumsum(0).flip(0)  # left[r]: sum of the squared errors after removing the first r
    removed = torch.tensor([k * n // SPARSIFICATION_STEPS for k in range(SPARSIFICATION_STEPS)])
    return (left[removed] / (n - removed)).sqrt()


def oracle_curve(error: torch.Tensor) -> torch.Tensor:
    """The sparsification curve of an uncertainty equal to the absolute error: the lowest one possible."""
    return sparsification_curve(error, error.abs())


def random_curve(error: torch.Tensor) -> torch.Tensor:
    """The expected curve of a random ordering: the full RMSE at every fraction."""
    rmse = error.to(torch.float64).square().mean().sqrt()
    return rmse.expand(SPARSIFICATION_STEPS)


def ause(curve: torch.Tensor, oracle: torch.Tensor) -> torch.Tensor:
    """Area under the sparsification error (curve - oracle) over the grid, divided by its span: metres."""
    return (curve - oracle).mean()


def per_image_uncertainty(
    pred: torch.Tensor, uncertainty: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """AUSE of the uncertainty and of a random ordering for each image of a batch.

    pred, uncertainty (>= 0), gt: (B, 1, H, W) metres; mask: (B, 1, H, W) transparent pixels. Returns values
    (B, 2) (ause_rmse, ause_rmse_random) and counted (B,) bool, False for images with fewer than ``MIN_PIXELS``
    valid pixels (their values are 0 and must be ignored).
    """
    if not pred.shape == uncertainty.shape == gt.shape == mask.shape:
        raise ValueError(
            f"pred {tuple(pred.shape)}, uncertainty {tuple(uncertainty.shape)}, gt {tuple(gt.shape)} and "
            f"mask {tuple(mask.shape)} must match"
        )
    check_prediction(pred)
    if torch.isnan(uncertainty).any() or (uncertainty < 0).any():
        raise ValueError(
            "uncertainty contains NaN or negative values; it must be a spread in metres (>= 0) at every pixel"
        )
    valid = mask.bool() & torch.isfinite(gt) & (gt > 0)
    rows = []
    for p, u, g, v in zip(pred, uncertainty, gt, valid, strict=True):
        error = p[v].to(torch.float64) - g[v].to(torch.float64)
        if error.numel() < MIN_PIXELS:
            rows.append(error.new_zeros(2))
            continue
        oracle = oracle_curve(error)
        rows.append(
            torch.stack([ause(sparsification_curve(error, u[v]), oracle), ause(random_curve(error), oracle)])
        )
    return torch.stack(rows), valid.flatten(1).sum(1) >= MIN_PIXELS


def summarize_uncertainty(values: torch.Tensor, counted: torch.Tensor) -> dict[str, float]:
    """Means over counted images of (N, 2) per-image AUSE values, their ratio and the number of images."""
    n = int(counted.sum())
    means = values[counted].mean(0) if n else torch.full((2,), float("nan"))
    ause_rmse, ause_random = float(means[0]), float(means[1])
    ratio = ause_rmse / ause_random if ause_random > 0 else float("nan")
    return dict(zip(UNCERTAINTY_NAMES, (ause_rmse, ause_random, ratio), strict=True)) | {"num_images": n}


class UncertaintyMetrics(PerImageRows):
    """Accumulates per-image AUSE over a loop, per dataset subset (gathered and de-duplicated like depth)."""

    def __init__(self, **kwargs):
        super().__init__(extra=("group",), **kwargs)

    def update(
        self,
        pred: torch.Tensor,
        uncertainty: torch.Tensor,
        gt: torch.Tensor,
        mask: torch.Tensor,
        index: torch.Tensor,
        group: torch.Tensor | None = None,
    ) -> None:
        values, counted = per_image_uncertainty(pred, uncertainty, gt, mask)
        self.values.append(values)
        self.counted.append(counted)
        self.index.append(index.reshape(-1).to(torch.long))
        self.group.append(group_column(index, group))

    def compute(self) -> dict:
        """``{"overall": {...}, "groups": {g: {...}}}`` with floats (``num_images`` an int)."""
        values, counted, _, group = self.rows()
        return summarize_by_group(summarize_uncertainty, values, counted, group)
