"""Depth denoising that keeps silhouettes: a median over each pixel's own surface.

A grasp planner reads surface normals and contact extremes off single pixels, so per-pixel noise of a few
millimetres (a sensor's, or the speckle a learned decoder copies from a noisy RGB) fails grasps that a smooth
error of the same size leaves intact (``benchmarks/bench_grasp_tolerance.py --errors``). A plain median would
also pull a silhouette towards the background behind it; here a neighbour counts only when it lies on the same
surface: valid, within ``max_jump`` in depth of the centre pixel, and inside ``mask`` when one is given.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F


def surface_median(
    depth: torch.Tensor | np.ndarray,
    size: int,
    max_jump: float = float("inf"),
    mask: torch.Tensor | np.ndarray | None = None,
) -> torch.Tensor | np.ndarray:
    """``depth`` (B, 1, H, W) tensor or (H, W) array, 0 = missing, with every valid pixel (inside ``mask`` if
    given) replaced by the median of the ``size`` x ``size`` window's pixels on its surface (see the module
    docstring); ``size`` < 3 returns ``depth`` itself. The type of ``depth`` comes back."""
    if size < 3:
        return depth
    if size % 2 == 0:
        raise ValueError(f"the median window must be odd, got {size}")
    as_array = isinstance(depth, np.ndarray)
    values = torch.from_numpy(np.asarray(depth, np.float32))[None, None] if as_array else depth
    keep = values > 0
    if mask is not None:
        keep &= torch.from_numpy(np.asarray(mask, bool))[None, None] if as_array else mask.bool()
    radius, (b, _, h, w) = size // 2, values.shape
    windows = F.unfold(F.pad(values, (radius,) * 4), size).view(b, size * size, h, w)
    inside = F.unfold(F.pad(keep.float(), (radius,) * 4), size).view(b, size * size, h, w) > 0.5
    inside &= (windows - values).abs() <= max_jump
    median = torch.where(inside, windows, torch.full_like(windows, float("nan"))).nanmedian(dim=1).values
    out = torch.where(keep[:, 0], median, values[:, 0])[:, None]
    return out[0, 0].numpy() if as_array else out
