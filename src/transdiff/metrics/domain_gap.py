"""How a set's raw depth fails, for comparing renders with real frames (the domain-gap report).

Over the pixels with ground truth, pooled over frames: on the glass, the share without depth, with a hit on the
glass (within ``tolerance`` of the ground truth), with the background behind it (farther by more than
``tolerance``) or with something in front, and the hits' median signed offset from the glass's surface (within
the tolerance by definition: a real D435's lie behind it, its stereo match mixing the glass's texture with the
background's); off the glass, the share without depth and the median absolute error where there is depth. A
generator change that moves these towards the real frames' moves the renders towards what a network meets on a
robot.
"""

from __future__ import annotations

import torch
from torchmetrics import Metric

GAP_NAMES = (
    "glass_missing",
    "glass_surface_hit",
    "glass_background",
    "glass_in_front",
    "glass_hit_offset_m",
    "rest_missing",
    "rest_median_error_m",
)


class RawDepthGap(Metric):
    """The raw depth's failure shares (module docstring) of every frame it is updated with."""

    full_state_update = False

    def __init__(self, tolerance: float = 0.01):
        super().__init__()
        self.tolerance = tolerance
        # glass: pixels, missing, hit, behind, in front; rest: pixels, missing
        self.add_state("counts", default=torch.zeros(7, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("hit_errors", default=[], dist_reduce_fx="cat")
        self.add_state("rest_errors", default=[], dist_reduce_fx="cat")

    def update(self, raw: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> None:
        """raw, gt: (..., H, W) metres, 0 = missing; mask: the same shape, True on the glass."""
        valid = gt > 0
        glass, rest = mask & valid, ~mask & valid
        returned = raw > 0
        error = (raw - gt).to(torch.float64)
        hit = returned & (error.abs() <= self.tolerance)
        self.counts += torch.stack(
            [
                glass.sum(),
                (glass & ~returned).sum(),
                (glass & hit).sum(),
                (glass & returned & (error > self.tolerance)).sum(),
                (glass & returned & (error < -self.tolerance)).sum(),
                rest.sum(),
                (rest & ~returned).sum(),
            ]
        ).to(torch.float64)
        self.hit_errors.append(error[glass & hit])
        self.rest_errors.append(error[rest & returned].abs())

    def compute(self) -> dict[str, float]:
        glass, missing, hit, behind, front, rest, rest_missing = self.counts.tolist()
        values = (
            share(missing, glass),
            share(hit, glass),
            share(behind, glass),
            share(front, glass),
            _median(self.hit_errors),
            share(rest_missing, rest),
            _median(self.rest_errors),
        )
        return dict(zip(GAP_NAMES, values, strict=True))


def _median(errors: torch.Tensor | list[torch.Tensor]) -> float:
    """The median of a list state (a tensor once synced across processes); NaN when it holds nothing."""
    errors = errors if isinstance(errors, torch.Tensor) else torch.cat(errors)
    return float(errors.median()) if errors.numel() else float("nan")


def share(part: float, whole: float) -> float:
    return part / whole if whole else float("nan")
