"""Uncertainty quality (sparsification curves, AUSE) against values computed by hand, and its logging; the energy's
faster uncertainty (fewer modes, a looser Lanczos tolerance) against its 40 exact modes."""

import inspect
import math

import lightning as L
import numpy as np
import pytest
import torch

from transdiff.callbacks.metrics import DepthMetricsLogger, nest_results
from transdiff.experiment import group_sections
from transdiff.geometry.depth2depth import MODE_TOL, complete_depth, posterior_std, sphere_scene
from transdiff.metrics.uncertainty import (
    MIN_PIXELS,
    SPARSIFICATION_FRACTIONS,
    UncertaintyMetrics,
    ause,
    oracle_curve,
    per_image_uncertainty,
    random_curve,
    sparsification_curve,
)
from transdiff.models.cleargrasp import ClearGraspBaseline

# Four pixels with errors 0, 1, -2, 3 m; of 4 pixels the grid removes floor(f * 4): 0, 1, 2, 3 at five fractions each.
ERROR = torch.tensor([0.0, 1.0, -2.0, 3.0], dtype=torch.float64)
# remaining squared errors {0,1,4,9}, {0,1,4}, {0,1}, {0}
ORACLE = [math.sqrt(14 / 4), math.sqrt(5 / 3), math.sqrt(1 / 2), 0.0]
# the most uncertain pixel is the exact one: {0,1,4,9}, {1,4,9}, {4,9}, {9}
ANTI = [math.sqrt(14 / 4), math.sqrt(14 / 3), math.sqrt(13 / 2), 3.0]


def _five_each(values):
    return [v for v in values for _ in range(5)]


def _image(values, shape=(1, 1, 1, -1)):
    return torch.as_tensor(values, dtype=torch.float64).view(*shape)


def test_the_grid_is_twenty_fractions_from_zero():
    assert len(SPARSIFICATION_FRACTIONS) == 20
    assert SPARSIFICATION_FRACTIONS[0] == 0 and SPARSIFICATION_FRACTIONS[-1] == pytest.approx(0.95)


def test_curves_by_hand():
    anti = sparsification_curve(ERROR, torch.tensor([3.0, 2.0, 1.0, 0.0]))
    assert anti.tolist() == pytest.approx(_five_each(ANTI))
    assert oracle_curve(ERROR).tolist() == pytest.approx(_five_each(ORACLE))
    assert random_curve(ERROR).tolist() == pytest.approx([math.sqrt(3.5)] * 20)
    assert ause(anti, oracle_curve(ERROR)).item() == pytest.approx(
        sum(a - o for a, o in zip(ANTI, ORACLE, strict=True)) / 4
    )


def test_uncertainty_ordered_as_the_error_has_zero_ause():
    # any increasing function of the absolute error orders the pixels as the oracle does
    values, counted = per_image_uncertainty(
        _image(ERROR.repeat(5) * torch.arange(1, 21) + 2),
        _image(ERROR.abs().repeat(5) * torch.arange(1, 21) * 7 + 0.1),
        _image(torch.full((20,), 2.0)),
        _image(torch.ones(20, dtype=torch.bool)),
    )
    assert counted.tolist() == [True]
    assert values[0, 0].item() == pytest.approx(0.0, abs=1e-12)
    assert values[0, 1].item() > 0


def test_random_ordering_ause_is_the_analytic_value_and_what_random_orderings_average_to():
    error = ERROR.repeat(5)  # 20 pixels: removed at fraction k / 20 are k pixels
    _, ause_random = per_image_uncertainty(
        _image(error + 1), _image(torch.zeros(20)), _image(torch.ones(20)), _image(torch.ones(20))
    )[0][0]
    full = math.sqrt(3.5)
    left = sorted((e * e for e in error.tolist()), reverse=True)  # the oracle removes the largest first
    oracle = [math.sqrt(sum(left[k:]) / (20 - k)) for k in range(20)]
    assert ause_random.item() == pytest.approx(sum(full - o for o in oracle) / 20)

    generator = torch.Generator().manual_seed(0)
    error = torch.randn(2000, generator=generator, dtype=torch.float64)
    oracle = oracle_curve(error)
    sampled = torch.stack(
        [
            ause(
                sparsification_curve(error, torch.rand(2000, generator=generator, dtype=torch.float64)),
                oracle,
            )
            for _ in range(200)
        ]
    )
    assert sampled.mean().item() == pytest.approx(ause(random_curve(error), oracle).item(), rel=0.02)


def test_anti_correlated_uncertainty_is_worse_than_random():
    error = torch.linspace(-1.0, 1.0, 40, dtype=torch.float64)
    values, _ = per_image_uncertainty(
        _image(error + 2), _image(2 - error.abs()), _image(torch.full((40,), 2.0)), _image(torch.ones(40))
    )
    ause_rmse, ause_random = values[0].tolist()
    assert ause_rmse > ause_random > 0


def test_mean_over_images_per_group_without_small_or_duplicate_images():
    metric = UncertaintyMetrics()
    gt = torch.full((3, 1, 5, 5), 2.0)
    generator = torch.Generator().manual_seed(1)
    pred = gt + 0.1 * torch.randn(gt.shape, generator=generator)
    error = (pred - gt).abs()
    uncertainty = torch.stack([error[0], torch.rand(1, 5, 5, generator=generator), error[2]])
    mask = torch.ones_like(gt, dtype=torch.bool)
    mask[2].view(-1)[: 25 - MIN_PIXELS + 1] = False  # image 2 keeps MIN_PIXELS - 1 pixels: not counted
    metric.update(pred, uncertainty, gt, mask, index=torch.tensor([0, 1, 2]), group=torch.tensor([0, 1, 1]))
    metric.update(pred[1:2], uncertainty[1:2], gt[1:2], mask[1:2], torch.tensor([1]), torch.tensor([1]))
    result = metric.compute()
    expected, counted = per_image_uncertainty(pred, uncertainty, gt, mask)
    assert counted.tolist() == [True, True, False]
    overall = result["overall"]
    assert overall["num_images"] == 2
    assert overall["ause_rmse"] == pytest.approx(expected[:2, 0].mean().item())
    assert overall["ause_rmse_random"] == pytest.approx(expected[:2, 1].mean().item())
    assert overall["ause_ratio"] == pytest.approx(overall["ause_rmse"] / overall["ause_rmse_random"])
    assert result["groups"][0]["ause_rmse"] == pytest.approx(0.0, abs=1e-12)
    assert result["groups"][1]["num_images"] == 1


@pytest.mark.parametrize(
    ("uncertainty", "message"),
    [
        (torch.ones(1, 1, 2, 3), "must match"),
        (torch.full((1, 1, 2, 2), float("nan")), "NaN or negative"),
        (-torch.ones(1, 1, 2, 2), "NaN or negative"),
    ],
)
def test_bad_uncertainty_is_an_error(uncertainty, message):
    ones = torch.ones(1, 1, 2, 2)
    with pytest.raises(ValueError, match=message):
        UncertaintyMetrics().update(ones, uncertainty, ones, ones.bool(), torch.zeros(1))


class _Frames(torch.utils.data.Dataset):
    """Six 8x8 frames in two subsets, half of each frame transparent."""

    subsets = ["test-known", "test-novel"]

    def __len__(self):
        return 6

    def __getitem__(self, i):
        mask = torch.zeros(1, 8, 8, dtype=torch.bool)
        mask[:, :, :4] = True
        return {
            "gt_depth": torch.full((1, 8, 8), 1.0 + i / 10),
            "mask": mask,
            "glass_ids": mask.to(torch.int32),  # one glass of 32 pixels a frame
            "index": i,
            "subset_index": i % 2,
        }


class _NoisyDepth(L.LightningModule):
    """Ground truth plus noise, with the exact absolute error as its uncertainty (when asked)."""

    def __init__(self, with_uncertainty: bool):
        super().__init__()
        self.with_uncertainty = with_uncertainty

    def test_step(self, batch, batch_idx):
        generator = torch.Generator().manual_seed(batch_idx)
        depth = batch["gt_depth"] + 0.05 * torch.randn(batch["gt_depth"].shape, generator=generator)
        outputs = {"depth": depth}
        if self.with_uncertainty:
            outputs["uncertainty"] = (depth - batch["gt_depth"]).abs()
        return outputs


def _test_loop(with_uncertainty: bool) -> dict[str, float]:
    trainer = L.Trainer(
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        callbacks=[DepthMetricsLogger()],
    )
    loader = torch.utils.data.DataLoader(_Frames(), batch_size=4)
    return trainer.test(_NoisyDepth(with_uncertainty), dataloaders=loader, verbose=False)[0]


def test_the_callback_logs_uncertainty_metrics_apart_from_the_depth_metrics():
    logged = _test_loop(with_uncertainty=True)
    for name in ("ause_rmse", "ause_rmse_random", "ause_ratio", "num_images"):
        assert f"test/uncertainty/{name}" in logged
        for subset in _Frames.subsets:
            assert f"test/uncertainty/subset/{subset}/{name}" in logged
    assert logged["test/uncertainty/num_images"] == 6
    assert logged["test/uncertainty/ause_rmse"] == pytest.approx(0.0, abs=1e-7)
    assert logged["test/uncertainty/ause_rmse_random"] > 0
    assert logged["test/uncertainty/subset/test-novel/num_images"] == 3

    without = _test_loop(with_uncertainty=False)
    assert not [key for key in without if "uncertainty" in key]
    depth_keys = {key: value for key, value in logged.items() if "uncertainty" not in key}
    assert nest_results("test", logged) == nest_results("test", depth_keys) == nest_results("test", without)
    assert set(nest_results("test", logged)) == {"transparent", "all"}

    section = group_sections({"test": logged})["test_uncertainty"]
    assert section["overall"]["num_images"] == 6
    assert section["overall"]["ause_rmse"] == logged["test/uncertainty/ause_rmse"]
    assert set(section["per_subset"]) == set(_Frames.subsets)
    assert section["per_subset"]["test-known"]["num_images"] == 3
    assert set(group_sections({"test": without})) == {"test_glass"}
    assert group_sections({"test": without})["test_glass"]["overall"]["num_glasses"] == 6


def test_the_depth_panel_shows_the_uncertainty_beside_the_error():
    from transdiff.visualize import depth_panel, plt

    b, h, w = 2, 12, 16
    gt = torch.full((b, 1, h, w), 0.6)
    batch = {
        "rgb": torch.rand(b, 3, h, w),
        "raw_depth": gt.clone(),
        "gt_depth": gt,
        "mask": torch.zeros(b, 1, h, w, dtype=torch.bool),
        "sample_id": ["a", "b"],
    }
    with_uncertainty = depth_panel(batch, gt + 0.01, uncertainty=torch.full_like(gt, 0.02))
    without = depth_panel(batch, gt + 0.01)
    titles = [axis.get_title() for axis in with_uncertainty.axes if axis.get_title()]
    assert titles[-1] == "uncertainty (m)" and len(titles) == 6
    assert "uncertainty (m)" not in [axis.get_title() for axis in without.axes]
    shown = with_uncertainty.axes[5].images[0].get_array()
    np.testing.assert_allclose(np.asarray(shown), 0.02)
    plt.close("all")


# ------------------------------------------------------------------ the energy's uncertainty, faster than 40 exact modes

SPHERES = ((-0.12, 0.02, 0.75, 0.08), (0.1, -0.04, 0.8, 0.1), (0.02, 0.12, 0.7, 0.06))
#: the pipeline's number of modes: ClearGraspBaseline's default (its one owner), and the measured choice
PIPELINE_MODES = inspect.signature(ClearGraspBaseline).parameters["uncertainty_modes"].default


def _three_glasses(seed: int):
    """Three spheres before a plane, their raw depth deleted but for 10 weak hits, ringed by B = 0.01: three
    floating glasses (1152 block pixels, the Lanczos path), and the exact 40-mode spread of their depth."""
    scene = sphere_scene(72, 96, spheres=SPHERES)
    weight = np.where(scene.occlusion_boundary, 0.0, 1.0).clip(0.01)
    glass = scene.sphere_mask
    v, u = np.nonzero(glass)
    pick = np.random.default_rng(seed).choice(len(v), 10, replace=False)
    hits = np.zeros_like(glass)
    hits[v[pick], u[pick]] = True
    args = (scene.depth, scene.normals, weight, scene.K, glass & ~hits, np.where(hits, 0.3, 1.0))
    exact = posterior_std(*args, residual_std=1.0, modes=40, mode_tol=0.0)
    return scene, args, exact


def _ranking(fast: np.ndarray, exact: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
    """Over the block (exact > 0): Spearman's rank correlation, the share of the exact top decile in the fast
    one, and fast / exact over the block and over the exact top decile."""
    block = exact > 0
    top = block & (exact >= np.quantile(exact[block], 0.9))
    top_fast = fast >= np.quantile(fast[block], 0.9)
    rank = lambda x: np.argsort(np.argsort(x, kind="stable"), kind="stable")  # noqa: E731
    rho = float(np.corrcoef(rank(fast[block]), rank(exact[block]))[0, 1])
    ratio = fast / np.where(block, exact, 1.0)
    return rho, np.count_nonzero(top & top_fast) / np.count_nonzero(top), ratio[block], ratio[top]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_default_lanczos_tolerance_keeps_the_40_mode_uncertainty(seed):
    """Eigenvalues to MODE_TOL instead of machine precision: the same 40 modes, so the same spread (measured
    within 1e-5 on the top decile, rank correlation >= 0.9997) and the same AUSE against the depth's error."""
    scene, args, exact = _three_glasses(seed)
    fast = posterior_std(*args, residual_std=1.0, modes=40)  # MODE_TOL
    assert MODE_TOL > 0
    rho, shared, ratio, top = _ranking(fast, exact)
    assert rho > 0.999 and shared >= 0.99
    assert np.abs(top - 1.0).max() < 1e-3 and abs(np.median(ratio) - 1.0) < 1e-4
    depth = complete_depth(*args)
    as_image = lambda x: torch.from_numpy(np.asarray(x, dtype=np.float64))[None, None]  # noqa: E731
    glass = torch.from_numpy(scene.sphere_mask)[None, None]
    (ause_exact, _), (ause_fast, _) = (
        per_image_uncertainty(as_image(depth), as_image(std), as_image(scene.depth), glass)[0][0].tolist()
        for std in (exact, fast)
    )
    assert ause_fast == pytest.approx(ause_exact, rel=0.005)


#: per mode count, the floor of (Spearman, share of the top decile kept, median ratio over the block, over the
#: top decile) against the 40 exact modes, each below the three seeds' measured minimum
FEWER_MODES_FLOORS = {25: (0.985, 0.8, 0.95, 0.85), 12: (0.96, 0.5, 0.85, 0.65)}


@pytest.mark.parametrize("modes", sorted(FEWER_MODES_FLOORS))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fewer_modes_rank_the_pixels_as_the_40_modes(modes, seed):
    """The pipeline's modes (at MODE_TOL) against the 40 exact ones on three floating glasses: the pixels ranked
    alike and the values lower by the modes left out, never higher. Measured over the seeds: 25 modes Spearman
    0.993-0.996, 86-87% of the top decile kept, median ratio 0.96-0.98 over the block and 0.88-0.94 over the top
    decile; 12 modes (the pipeline's) 0.966-0.984, 56-74%, 0.87-0.91 and 0.71-0.86. The 40-mode values are
    not the target: how well the spread ranks the refined depth's errors is, and on the cpu set's 200 test
    frames TransDiff's AUSE / random is 0.670 at 12 modes against 0.678 at 25 (0.866 against 0.879 on the
    fixture frames), at half the real D435 frame's cost."""
    assert PIPELINE_MODES in FEWER_MODES_FLOORS
    _, args, exact = _three_glasses(seed)
    fast = posterior_std(*args, residual_std=1.0, modes=modes)
    rho, shared, ratio, top = _ranking(fast, exact)
    min_rho, min_shared, min_ratio, min_top = FEWER_MODES_FLOORS[modes]
    assert rho > min_rho
    assert shared >= min_shared
    assert np.median(ratio) >= min_ratio and np.median(top) >= min_top
    assert top.max() <= 1.0 + 1e-3  # a truncated sum of positive terms: the modes left out only lower it
