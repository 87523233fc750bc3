"""Depth metrics against values computed by hand."""

import math

import numpy as np
import pytest
import torch

from transdiff.metrics.depth import METRIC_NAMES, DepthMetrics, per_image_metrics


def _t(values):
    return torch.tensor(values, dtype=torch.float32).view(1, 1, 1, -1)


def test_per_image_metrics_by_hand():
    pred, gt = _t([1.0, 2.2, 2.7, 0.0]), _t([1.0, 2.0, 3.0, 4.0])
    valid = torch.tensor([True, True, True, False]).view(1, 1, 1, -1)
    values, counted = per_image_metrics(pred, gt, valid)
    errors = [0.0, 0.2, 0.3]
    expected = {
        "rmse": math.sqrt(sum(e * e for e in errors) / 3),
        "rel": (0.0 + 0.2 / 2.0 + 0.3 / 3.0) / 3,
        "mae": sum(errors) / 3,
        # ratios 1, 1.1, 1.111: only the first is < 1.05 and < 1.10; all three are < 1.25
        "delta1.05": 100 / 3,
        "delta1.10": 100 / 3,
        "delta1.25": 100.0,
    }
    assert counted.tolist() == [True]
    for name, value in zip(METRIC_NAMES, values[0].tolist(), strict=True):
        assert value == pytest.approx(expected[name], rel=1e-6), name


def test_nan_and_zero_ground_truth_are_not_counted():
    pred = _t([1.0, 5.0, 5.0, 2.0])
    gt = _t([1.0, float("nan"), 0.0, 2.5])
    values, counted = per_image_metrics(pred, gt, torch.ones_like(gt, dtype=torch.bool))
    assert counted.item()
    assert values[0, 0].item() == pytest.approx(math.sqrt(0.25 / 2))
    assert values[0, 2].item() == pytest.approx(0.25)
    assert values[0, 3].item() == pytest.approx(50.0)


def test_missing_or_negative_prediction_fails_every_delta():
    values, _ = per_image_metrics(_t([0.0, -1.0]), _t([1.0, 1.0]), torch.ones(1, 1, 1, 2, dtype=torch.bool))
    assert values[0, 3:].tolist() == [0.0, 0.0, 0.0]
    assert values[0, 1].item() == pytest.approx(1.5)  # REL: (1 + 2) / 2


def test_nan_prediction_is_an_error():
    with pytest.raises(ValueError, match="NaN"):
        per_image_metrics(_t([float("nan")]), _t([1.0]), torch.ones(1, 1, 1, 1, dtype=torch.bool))


def test_mean_over_images_per_region_and_group_with_duplicates_removed():
    metric = DepthMetrics()
    gt = torch.ones(3, 1, 2, 2)
    pred = torch.stack([torch.full((1, 2, 2), v) for v in (1.1, 1.3, 2.0)])
    mask = torch.zeros(3, 1, 2, 2, dtype=torch.bool)
    mask[0, 0, 0, 0] = True
    mask[1, 0, :, :] = True  # image 2 has no transparent pixel: absent from the transparent mean
    pred[0, 0, 0, 0] = 1.5
    metric.update(pred, gt, mask, index=torch.tensor([0, 1, 2]), group=torch.tensor([0, 1, 1]))
    # the same image 2 again, as a padded DistributedSampler would deliver it: must not count twice
    metric.update(pred[2:], gt[2:], mask[2:], index=torch.tensor([2]), group=torch.tensor([1]))
    result = metric.compute()
    transparent = result["transparent"]
    assert transparent["overall"]["num_images"] == 2
    assert transparent["overall"]["mae"] == pytest.approx((0.5 + 0.3) / 2)
    assert transparent["groups"][1]["mae"] == pytest.approx(0.3)
    everything = result["all"]
    assert everything["overall"]["num_images"] == 3
    assert everything["overall"]["mae"] == pytest.approx(((0.5 + 0.1 * 3) / 4 + 0.3 + 1.0) / 3)
    assert everything["groups"][1]["num_images"] == 2


def test_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match="must match"):
        DepthMetrics().update(
            torch.ones(1, 1, 2, 2), torch.ones(1, 1, 2, 3), torch.ones(1, 1, 2, 3), torch.zeros(1)
        )


def test_metrics_agree_with_numpy_on_random_images():
    rng = np.random.default_rng(1)
    gt = rng.uniform(0.3, 1.5, (4, 1, 16, 16))
    gt[rng.random(gt.shape) < 0.2] = 0
    pred = gt + rng.normal(0, 0.05, gt.shape)
    mask = rng.random(gt.shape) < 0.5
    values, _ = per_image_metrics(torch.tensor(pred), torch.tensor(gt), torch.tensor(mask))
    for i in range(4):
        v = mask[i] & (gt[i] > 0)
        p, g = pred[i][v], gt[i][v]
        ratio = np.maximum(p / g, g / p)
        expected = [np.sqrt(np.mean((p - g) ** 2)), np.mean(np.abs(p - g) / g), np.mean(np.abs(p - g))]
        expected += [100 * np.mean(ratio < t) for t in (1.05, 1.10, 1.25)]
        np.testing.assert_allclose(values[i].numpy(), expected, rtol=1e-9)
