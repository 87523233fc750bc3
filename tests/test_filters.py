"""The masked median against hand-built depth: speckle removed, slopes and silhouettes kept."""

from __future__ import annotations

import pytest
import torch

from transdiff.geometry.filters import masked_median
from transdiff.pipeline import PipelineSettings


def test_the_glass_median_removes_speckle_and_keeps_the_silhouette():
    # a tilted glass face (0.5 m + 1 mm per column) on a table 40 cm behind it (0.9 m), 12 x 12 px
    truth = torch.full((1, 1, 12, 12), 0.9)
    glass = torch.zeros_like(truth, dtype=torch.bool)
    glass[..., 3:9, 3:9] = True
    truth[glass] = (0.5 + 0.001 * torch.arange(12.0)).expand(12, 12)[glass[0, 0]]
    depth = truth.clone()
    depth[0, 0, 5, 5] += 0.03  # a speckle pixel 3 cm off
    filtered = masked_median(depth, glass, 3)
    # inside, the speckle is gone and the slope kept; on the silhouette the window is one-sided, so the median is
    # at most one pixel's step (1 mm) off, and the table 40 cm behind never leaks in; the table is untouched
    inner = torch.zeros_like(glass)
    inner[..., 4:8, 4:8] = True
    torch.testing.assert_close(filtered[inner], truth[inner], atol=1e-6, rtol=0)
    assert (filtered[glass] - truth[glass]).abs().max() <= 0.001 + 1e-6
    torch.testing.assert_close(filtered[~glass], depth[~glass])
    assert masked_median(depth, glass, 0) is depth
    with pytest.raises(ValueError, match="odd"):
        masked_median(depth, glass, 4)


def test_the_pipeline_setting_takes_odd_windows_only():
    assert PipelineSettings(glass_median_px=5).glass_median_px == 5
    with pytest.raises(ValueError, match="odd window"):
        PipelineSettings(glass_median_px=4)
