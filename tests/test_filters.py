"""The surface median against hand-built depth: speckle removed, slopes and silhouettes kept."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from transdiff.geometry.filters import surface_median
from transdiff.pipeline import PipelineSettings


def _glass_on_table():
    """A tilted glass face (0.5 m + 1 mm per column) on a table 40 cm behind it (0.9 m), 12 x 12 px."""
    depth = np.full((12, 12), 0.9, np.float32)
    glass = np.zeros((12, 12), bool)
    glass[3:9, 3:9] = True
    depth[glass] = (0.5 + 0.001 * np.arange(12.0, dtype=np.float32))[None].repeat(12, 0)[glass]
    return depth, glass


def test_the_glass_median_removes_speckle_and_keeps_the_silhouette():
    truth, glass = _glass_on_table()
    depth = truth.copy()
    depth[5, 5] += 0.03  # a speckle pixel 3 cm off
    tensor = torch.from_numpy(depth)[None, None]
    filtered = surface_median(tensor, 3, mask=torch.from_numpy(glass)[None, None])[0, 0].numpy()
    # inside, the speckle is gone and the slope kept; on the silhouette the window is one-sided, so the median is
    # at most one pixel's step (1 mm) off, and the table 40 cm behind never leaks in; the table is untouched
    inner = np.zeros_like(glass)
    inner[4:8, 4:8] = True
    np.testing.assert_allclose(filtered[inner], truth[inner], atol=1e-6)
    assert np.abs(filtered[glass] - truth[glass]).max() <= 0.001 + 1e-6
    np.testing.assert_array_equal(filtered[~glass], depth[~glass])


def test_without_a_mask_the_depth_jump_keeps_each_surface_to_itself():
    truth, glass = _glass_on_table()
    depth = truth.copy()
    depth[5, 5] += 0.01  # within the 2 cm jump: a neighbour of its surface, and filtered away
    depth[0, 0] = 0.0  # a hole stays a hole, and no neighbour reads it
    filtered = surface_median(depth, 5, max_jump=0.02)
    assert isinstance(filtered, np.ndarray) and filtered[0, 0] == 0.0
    assert abs(filtered[5, 5] - truth[5, 5]) <= 0.002
    # the silhouette keeps the glass's depth, the table's edge the table's (a plain median would mix them)
    assert np.abs(filtered[glass] - truth[glass]).max() <= 0.002 + 1e-6
    np.testing.assert_allclose(filtered[~glass & (depth > 0)], 0.9, atol=1e-6)
    assert surface_median(depth, 0) is depth
    with pytest.raises(ValueError, match="odd"):
        surface_median(depth, 4)


def test_the_pipeline_setting_takes_odd_windows_only():
    assert PipelineSettings(glass_median_px=5).glass_median_px == 5
    with pytest.raises(ValueError, match="odd window"):
        PipelineSettings(glass_median_px=4)
