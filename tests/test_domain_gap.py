"""The domain-gap statistics (transdiff.metrics.domain_gap) against shares counted by hand on toy frames."""

import math

import pytest
import torch

from transdiff.metrics.domain_gap import RawDepthGap


def test_the_raw_depths_failure_shares_match_a_hand_count_pooled_over_frames():
    # frame 1: 4 glass pixels (missing, a hit 5 mm off, the background 10 cm behind, something 5 cm in front)
    # and 4 others (one missing, errors 2, 4, 6 mm); one pixel without ground truth counts nowhere
    gt = torch.tensor([[0.5, 0.5, 0.5, 0.5], [0.8, 0.8, 0.8, 0.8], [0.0, 0.8, 0.8, 0.8]])
    raw = torch.tensor([[0.0, 0.505, 0.6, 0.45], [0.0, 0.802, 0.804, 0.806], [0.7, 0.0, 0.0, 0.0]])
    mask = torch.zeros(3, 4, dtype=torch.bool)
    mask[0] = True
    mask[2, 1:] = True  # frame 1's last 3 glass pixels: all missing
    gap = RawDepthGap(tolerance=0.01)
    gap.update(raw[:2], gt[:2], mask[:2])
    gap.update(raw[2:], gt[2:], mask[2:])  # a second frame: only glass, all missing
    result = gap.compute()
    assert result["glass_missing"] == pytest.approx(4 / 7)
    assert result["glass_surface_hit"] == pytest.approx(1 / 7)
    assert result["glass_background"] == pytest.approx(1 / 7)
    assert result["glass_in_front"] == pytest.approx(1 / 7)
    assert result["glass_hit_offset_m"] == pytest.approx(0.005, abs=1e-6)  # the one hit, 5 mm behind
    assert result["rest_missing"] == pytest.approx(1 / 4)
    assert result["rest_median_error_m"] == pytest.approx(0.004, abs=1e-6)


def test_a_set_without_glass_has_undefined_glass_shares():
    gap = RawDepthGap()
    gap.update(torch.ones(2, 2), torch.ones(2, 2), torch.zeros(2, 2, dtype=torch.bool))
    result = gap.compute()
    assert math.isnan(result["glass_missing"]) and result["rest_missing"] == 0.0
    assert math.isnan(result["glass_hit_offset_m"])


def test_the_hits_offset_is_their_median_signed_error_nearer_hits_negative():
    gt = torch.full((1, 6), 0.6)
    raw = torch.tensor([[0.604, 0.607, 0.597, 0.6, 0.609, 0.7]])  # hits +4, +7, -3, 0, +9 mm; then background
    gap = RawDepthGap(tolerance=0.01)
    gap.update(raw, gt, torch.ones(1, 6, dtype=torch.bool))
    assert gap.compute()["glass_hit_offset_m"] == pytest.approx(0.004, abs=1e-6)
