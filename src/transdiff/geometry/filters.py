"""A median over a mask's own pixels: TransDiff's glass depth without its speckle.

The depth decoder's full-resolution RGB guidance copies the render's pixel noise into the glass depth as speckle,
with outliers of several centimetres. A grasp planner reads normals and contact extremes off single pixels, so
per-pixel noise fails grasps that a smooth error of the same size leaves intact (5 mm on the ground truth's glass,
20 scenes: farther 100% SR, nearer 94.1%, smooth 94.1%, per-pixel 79.7%; ``benchmarks/bench_grasp_tolerance.py
--errors``). Only the mask's pixels enter the median, so a glass's silhouette is not pulled towards the table
behind it. Two variants did worse: a median over the whole depth map before planning took the ground truth from
97.8% to 65.9% SR (it erases rims a pixel or two wide), and one that skips neighbours more than 2 cm away in depth
leaves exactly the large outliers in place (TransDiff 69.8% against 80.4%, 30 scenes).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def masked_median(depth: torch.Tensor, mask: torch.Tensor, size: int) -> torch.Tensor:
    """``depth`` (B, 1, H, W) with every ``mask`` pixel replaced by the median of the mask's pixels in the
    ``size`` x ``size`` window around it (torch's median: the lower middle value); ``size`` < 3 returns ``depth``
    itself. Only the mask's pixels gather their windows: the glass is a small part of a frame."""
    if size < 3:
        return depth
    if size % 2 == 0:
        raise ValueError(f"the median window must be odd, got {size}")
    radius = size // 2
    values = torch.where(mask, depth, torch.full_like(depth, float("nan")))
    padded = F.pad(values, (radius,) * 4, value=float("nan"))[:, 0]  # (B, H + 2r, W + 2r)
    frame, _, row, column = mask.nonzero(as_tuple=True)
    steps = torch.arange(size, device=depth.device)
    rows = (row[:, None] + steps.repeat_interleave(size)[None]).long()  # (N, size^2), the window row by row
    columns = (column[:, None] + steps.repeat(size)[None]).long()
    windows = padded[frame[:, None], rows, columns]
    out = depth.clone()
    out[mask] = windows.nanmedian(dim=1).values
    return out
