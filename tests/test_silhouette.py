"""Round-profile normals at a glass's occluding outline, and the refined depth they give, on the analytic upright
cylinder of ``test_support`` with priors as flat as a smooth network's: one normal for the whole side."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import ndimage

from test_support import cylinder_on_table
from transdiff.geometry.silhouette import round_profile_normals
from transdiff.geometry.support import SurfaceHitsConfig
from transdiff.models.cleargrasp import ClearGraspBaseline, oracle_priors


@pytest.fixture(scope="module")
def cylinder():
    """The batch, its glass mask, the side's pixels, true normals (3, H, W), the flat normals (the side's middle
    normal on all of the side, the cap's own on the cap), and the pixels around the glass (all occluding)."""
    batch, _ = cylinder_on_table()
    mask = batch["mask"][0, 0].numpy()
    truth = oracle_priors(batch)["normals"][0].numpy()
    cap = mask & np.all(np.isclose(truth, truth[:, :1, :1]), axis=0)  # the table's normal, up
    side = mask & ~cap
    rows, cols = np.nonzero(side)
    flat = truth.copy()
    flat[:, side] = truth[:, int(rows.mean()), int(cols.mean())][:, None]
    around = ndimage.binary_dilation(mask) & ~mask
    return batch, mask, side, truth, flat, around


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=0), -1.0, 1.0)))


def test_flat_normals_turn_with_the_cylinders_side_towards_its_outline(cylinder):
    batch, mask, side, truth, flat, around = cylinder
    profiled = round_profile_normals(flat, mask, around, batch["K"][0].numpy())
    assert np.allclose(np.linalg.norm(profiled[:, mask], axis=0), 1.0)
    near_sides = side & ~ndimage.binary_erosion(
        mask, np.ones((1, 3), bool), iterations=4
    )  # 4 px from left, right
    before, after = _angles_deg(flat, truth), _angles_deg(profiled, truth)
    assert np.median(before[near_sides]) > 40.0  # the middle's normal, 4 px from the sides
    assert np.median(after[near_sides]) < 10.0
    assert np.median(before[side]) > 25.0 and np.median(after[side]) < 7.0
    assert np.array_equal(profiled[:, ~mask], flat[:, ~mask])  # nothing outside the glass changes


def test_no_outline_no_change(cylinder):
    batch, mask, _, _, flat, _ = cylinder
    K = batch["K"][0].numpy()
    assert np.array_equal(round_profile_normals(flat, mask, np.zeros_like(mask), K), flat)
    with pytest.raises(ValueError, match=r"\(3, H, W\)"):
        round_profile_normals(np.moveaxis(flat, 0, -1), mask, mask, K)


def test_the_round_outline_makes_flat_normals_as_good_as_true_ones_for_the_refined_depth(cylinder):
    """The global optimization from the flat normals ends 3 mm worse (median over the glass) than from the true
    ones; with the round outline it is as good. (The priors are the labels' with the flat normals, passed as a
    network's would be: the oracle itself takes no profile.)"""
    batch, mask, _, truth, flat, _ = cylinder
    priors = oracle_priors(batch)
    gt = batch["gt_depth"][0, 0].numpy()

    def glass_error(normals: np.ndarray, outline_band_px: int) -> float:
        model = ClearGraspBaseline(surface_hits=SurfaceHitsConfig(), outline_band_px=outline_band_px)
        depth = model.optimize(batch, priors | {"normals": torch.from_numpy(normals)[None].float()})
        return float(np.median(np.abs(depth[0, 0].numpy() - gt)[mask]))

    true_normals, flat_cut, flat_round = glass_error(truth, 0), glass_error(flat, 0), glass_error(flat, 4)
    assert flat_cut > true_normals + 0.002
    assert flat_round < true_normals + 0.001
    assert ClearGraspBaseline(oracle=True, outline_band_px=4).outline_band_px == 0
