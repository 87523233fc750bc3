"""The masked median against hand-built depth: speckle removed, slopes and silhouettes kept; the sensor's depth
back outside the predicted glass."""

from __future__ import annotations

import pytest
import torch

from transdiff.geometry.filters import masked_median
from transdiff.pipeline import PipelineSettings, keep_sensor_depth, smooth_glass_correction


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


def test_the_glass_median_is_the_median_of_each_windows_mask_pixels():
    """Against numpy's median of the mask pixels of each window, pixel by pixel, on random depth and masks (two
    frames, glass at the borders too); torch's median of an even count is the lower middle value."""
    import numpy as np

    generator = torch.Generator().manual_seed(0)
    depth = torch.rand((2, 1, 9, 13), generator=generator)
    mask = torch.rand((2, 1, 9, 13), generator=generator) > 0.4
    filtered = masked_median(depth, mask, 5)
    values, inside = depth.numpy(), mask.numpy()
    for b, _, y, x in zip(*np.nonzero(inside), strict=True):
        window = (slice(max(y - 2, 0), y + 3), slice(max(x - 2, 0), x + 3))
        kept = np.sort(values[b, 0][window][inside[b, 0][window]])
        assert filtered[b, 0, y, x].item() == pytest.approx(kept[(len(kept) - 1) // 2], abs=0)
    torch.testing.assert_close(filtered[~mask], depth[~mask], rtol=0, atol=0)


def test_the_pipeline_setting_takes_odd_windows_only():
    assert PipelineSettings(glass_median_px=5).glass_median_px == 5
    with pytest.raises(ValueError, match="odd window"):
        PipelineSettings(glass_median_px=4)


def test_the_pipeline_smooths_the_correction_and_keeps_the_refined_outline():
    # across a glass 7 px wide the refined depth recedes like a cylinder's (r 3 cm) towards the outline;
    # TransDiff adds 2 mm everywhere and one speckle pixel 3 cm off
    columns = torch.arange(7.0) - 3.0
    profile = 0.5 + 0.03 - torch.sqrt(0.03**2 - (0.0099 * columns) ** 2)
    refined = torch.full((1, 1, 7, 11), 0.9)
    refined[..., :, 2:9] = profile
    glass = torch.zeros_like(refined, dtype=torch.bool)
    glass[..., :, 2:9] = True
    depth = refined + 0.002
    depth[0, 0, 3, 5] += 0.03
    out = {"depth": depth, "refined_depth": refined, "mask_prob": glass.float()}
    smoothed = smooth_glass_correction(out, 5, 0.5)["depth"]
    torch.testing.assert_close(smoothed[glass], refined[glass] + 0.002, atol=1e-6, rtol=0)
    torch.testing.assert_close(smoothed[~glass], depth[~glass])
    # the median of the depth itself pulls the outline towards the middle: millimetres nearer than it is
    flattened = masked_median(depth, glass, 5)
    outline = glass & ~torch.roll(glass, 1, -1) | glass & ~torch.roll(glass, -1, -1)
    assert (depth - flattened)[outline].min() > 0.005


def test_the_sensor_depth_comes_back_outside_the_glass_at_the_refiners_threshold():
    """A glass the network gives P = 0.3: at the threshold 0.5 it is not glass and the sensor's depth (the
    surface seen through it) comes back over the completion; at 0.2 the completion stays there."""
    raw = torch.full((1, 1, 6, 8), 1.3)
    prob = torch.zeros(1, 1, 6, 8)
    prob[..., 2:4, 2:5] = 0.3
    out = {"depth": torch.ones(1, 1, 6, 8), "mask_prob": prob, "uncertainty": torch.full((1, 1, 6, 8), 0.1)}
    glass = prob > 0
    at_half, at_fifth = keep_sensor_depth(out, raw, 0, 0.5), keep_sensor_depth(out, raw, 0, 0.2)
    assert (at_half["depth"] == 1.3).all() and (at_half["uncertainty"] == 0).all()
    assert (at_fifth["depth"][glass] == 1.0).all() and (at_fifth["depth"][~glass] == 1.3).all()
    assert (at_fifth["uncertainty"][glass] == 0.1).all()
