"""The per-glass error against hand-computed values on a two-object frame."""

import numpy as np
import pytest
import torch

from transdiff.data.sample import label_glasses
from transdiff.metrics.glass import MIN_GLASS_PIXELS, GlassMetrics, per_glass_errors


def _two_glass_frame():
    """A 10x20 frame: glass 3 on columns 0-4 (50 px), glass 7 on columns 10-14 (50 px), ground truth 1 m.

    Glass 3 is off by 0.5 cm on 30 pixels and 4 cm on 20 (median 0.5 cm); glass 7 by 6 cm on all but 10 pixels,
    which are exact (median 6 cm)."""
    gt = torch.ones(1, 1, 10, 20)
    ids = torch.zeros(1, 1, 10, 20, dtype=torch.int32)
    ids[..., 0:5] = 3
    ids[..., 10:15] = 7
    pred = gt.clone()
    pred[..., 0:3, 0:5] += 0.04  # 15 px ... plus 5 below
    pred[..., 3, 0:5] += 0.04
    pred[..., 4:10, 0:5] += 0.005
    pred[..., 2:10, 10:15] += 0.06
    return pred, gt, ids


def test_per_glass_median_by_hand():
    pred, gt, ids = _two_glass_frame()
    errors, image, glass = per_glass_errors(pred, gt, ids)
    assert glass.tolist() == [3, 7] and image.tolist() == [0, 0]
    # glass 3: 20 pixels at 4 cm, 30 at 0.5 cm -> median 0.5 cm; glass 7: 40 at 6 cm, 10 exact -> 6 cm
    assert errors.tolist() == pytest.approx([0.005, 0.06], abs=1e-6)
    # signed: glass 3 placed too near by 0.5 cm instead (its pixels the other side of the truth), glass 7 as is
    pred[..., 0:10, 0:5] = 2 * gt[..., 0:10, 0:5] - pred[..., 0:10, 0:5]
    signed, _, _ = per_glass_errors(pred, gt, ids, signed=True)
    assert signed.tolist() == pytest.approx([-0.005, 0.06], abs=1e-6)


def test_summary_shares_and_missing_ground_truth():
    pred, gt, ids = _two_glass_frame()
    gt[..., :, 10:14] = 0.0  # glass 7 keeps 10 pixels with ground truth: too few to count
    metric = GlassMetrics()
    metric.update(pred, gt, ids, torch.tensor([4]), torch.tensor([1]))
    summary = metric.compute()
    assert summary["overall"]["num_glasses"] == 1 and 10 < MIN_GLASS_PIXELS
    assert summary["overall"]["median_error"] == pytest.approx(0.005, abs=1e-6)

    metric = GlassMetrics()
    pred, gt, ids = _two_glass_frame()
    metric.update(pred, gt, ids, torch.tensor([4]), torch.tensor([1]))
    metric.update(pred, gt, ids, torch.tensor([4]), torch.tensor([1]))  # a padded repeat is counted once
    overall = metric.compute()["overall"]
    assert overall["num_glasses"] == 2
    assert overall["median_error"] == pytest.approx((0.005 + 0.06) / 2, abs=1e-6)
    assert (overall["under_1cm"], overall["under_2cm"], overall["under_5cm"], overall["over_5cm"]) == (
        50.0,
        50.0,
        50.0,
        50.0,
    )
    assert metric.worst(1) == [(4, 7, pytest.approx(0.06, abs=1e-6))]


def test_glass_ids_from_instances_or_mask_components():
    mask = np.zeros((6, 8), bool)
    mask[1:3, 1:3] = True
    mask[4:6, 5:8] = True
    mask[3, 3] = True  # touches the first blob diagonally: the same component
    labels = label_glasses(mask)
    assert sorted(np.unique(labels).tolist()) == [0, 1, 2]
    assert labels[3, 3] == labels[1, 1] != labels[5, 6]
    instance = np.full((6, 8), 9, np.int32)
    assert np.array_equal(label_glasses(mask, instance), np.where(mask, 9, 0))


def test_worst_glasses_picture_keeps_the_largest_errors(tmp_path):
    from types import SimpleNamespace

    from transdiff.callbacks.worst_glasses import WorstGlasses

    pred, gt, ids = _two_glass_frame()
    batch = {"gt_depth": gt, "glass_ids": ids, "rgb": torch.rand(1, 3, 10, 20), "sample_id": ["frame"]}
    callback = WorstGlasses(count=1, margin_px=1)
    callback.on_test_epoch_start(None, None)
    callback.on_test_batch_end(None, None, {"depth": pred}, batch, 0)
    assert [crop["title"] for _, _, crop in callback._kept] == ["frame #7: 6.0 cm"]
    assert callback._kept[0][2]["glass"].shape == (10, 7)  # columns 10-14 and a 1-pixel margin
    callback.on_test_epoch_end(SimpleNamespace(default_root_dir=str(tmp_path)), None)
    assert (tmp_path / "worst_glasses.png").stat().st_size > 0
