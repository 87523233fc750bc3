"""The refined depth of a glass with no contact edge: a cylinder standing on a table, ringed by occlusion labels.

The sensor sees it as it sees glass: holes, the table through it, and noisy hits on it. ClearGrasp's rule deletes
all of that and leaves the cylinder held only by the floor of the boundary weight; keeping the hits in front of
the support plane as weak data places it.
"""

import numpy as np
import pytest
import torch
from scipy import ndimage

from transdiff.data.sample import OCCLUSION, build_sample
from transdiff.geometry.camera import pixel_rays
from transdiff.geometry.support import SurfaceHitsConfig, fit_plane, support_plane, surface_hits
from transdiff.models.cleargrasp import ClearGraspBaseline, refined_uncertainty

WIDTH, HEIGHT, FOCAL = 160, 120, 140.0


def cylinder_on_table(seed: int = 0, elevation_deg: float = 50.0):
    """Exact depth and normals of an upright capped cylinder (r 4 cm, h 12 cm) on a plane 0.6 m away, and a raw
    depth with 40% holes, 30% table seen through and 8 mm noisy hits on the glass (patches, seeded)."""
    rng = np.random.default_rng(seed)
    K = np.array([[FOCAL, 0, (WIDTH - 1) / 2], [0, FOCAL, (HEIGHT - 1) / 2], [0, 0, 1.0]])
    rays = pixel_rays(K, HEIGHT, WIDTH)
    elevation = np.radians(elevation_deg)
    up = np.array([0.0, -np.cos(elevation), -np.sin(elevation)])  # table normal, toward the camera
    foot = np.array([0.0, 0.05, 0.6])
    table = (foot @ up) / (rays @ up)
    radius, height = 0.04, 0.12
    # side: |(t r - foot)_perp| = radius, 0 <= axial <= height; cap: (t r - top) . up = 0 inside the radius
    axial = rays @ up
    perp = rays - axial[..., None] * up
    w = -foot - (-foot @ up) * up
    a, b, c = (perp**2).sum(-1), perp @ w, w @ w - radius**2
    disc = b**2 - a * c
    t_side = (-b - np.sqrt(np.maximum(disc, 0))) / a
    along = t_side * axial - foot @ up
    t_side = np.where((disc > 0) & (along >= 0) & (along <= height), t_side, np.inf)
    top = foot + height * up
    t_cap = (top @ up) / axial
    cap_points = rays * t_cap[..., None] - top
    on_cap = ((cap_points - (cap_points @ up)[..., None] * up) ** 2).sum(-1) <= radius**2
    t_cap = np.where(on_cap & (axial < 0), t_cap, np.inf)
    t_glass = np.minimum(t_side, t_cap)
    mask = t_glass < table
    side = rays * t_side[..., None] - foot
    side_normals = side - (side @ up)[..., None] * up
    side_normals /= np.linalg.norm(side_normals, axis=-1, keepdims=True).clip(1e-9)
    normals = np.where((t_cap < t_side)[..., None], up, side_normals)
    normals = np.where(mask[..., None], normals, up)
    depth = np.where(mask, t_glass, table)

    field = ndimage.gaussian_filter(rng.normal(size=depth.shape), 2.0)
    rank = np.argsort(np.argsort(field[mask])) / mask.sum()
    outcome = np.zeros(depth.shape, int)
    outcome[mask] = np.select([rank < 0.4, rank < 0.7], [1, 2], 3)  # hole, see-through, hit
    raw = depth + rng.normal(0, 0.0005, depth.shape)
    raw[outcome == 1] = 0.0
    raw[outcome == 2] = table[outcome == 2]
    raw[outcome == 3] += rng.normal(0, 0.008, (outcome == 3).sum())
    # every glass pixel next to the table is an occlusion boundary: no contact edge anywhere
    boundaries = np.where(mask & ndimage.binary_dilation(~mask), OCCLUSION, 0)
    sample = build_sample(
        rgb=np.zeros((HEIGHT, WIDTH, 3), np.float32),
        raw_depth=raw.astype(np.float32),
        gt_depth=depth.astype(np.float32),
        mask=mask,
        boundaries=boundaries,
        normals=normals.astype(np.float32),
        K=K,
        sample_id="cylinder",
        subset="analytic",
    )
    return {k: v[None] if isinstance(v, torch.Tensor) else v for k, v in sample.items()}, outcome


def _glass_error(model: ClearGraspBaseline, batch: dict) -> float:
    depth = model.refine(batch)["depth"]
    on_glass = batch["mask"]
    return float((depth - batch["gt_depth"])[on_glass].abs().median())


def test_surface_hits_place_a_glass_without_contact_edge():
    batch, _ = cylinder_on_table()
    placed = _glass_error(ClearGraspBaseline(oracle=True, surface_hits=SurfaceHitsConfig()), batch)
    floating = _glass_error(ClearGraspBaseline(oracle=True, surface_hits=None), batch)
    assert placed < 0.005, f"median glass error {placed * 100:.2f} cm with the sensor's hits kept"
    assert floating > 2 * placed  # ClearGrasp's rule alone leaves it off


def test_hits_are_told_from_the_table_seen_through_the_glass():
    batch, outcome = cylinder_on_table(seed=1)
    raw, K = batch["raw_depth"][0, 0].numpy(), batch["K"][0].numpy()
    mask = batch["mask"][0, 0].numpy()
    config = SurfaceHitsConfig()
    plane = support_plane(np.where(mask, 0.0, raw), K, config)
    assert plane is not None and plane.share > 0.95
    hits = surface_hits(raw, mask, K, plane, config)
    # every see-through pixel is rejected; hits on the lowest 1 cm of the glass are lost, the rest kept
    assert not hits[outcome == 2].any()
    assert hits[outcome == 3].mean() > 0.8


def test_plane_fit_recovers_a_known_plane_with_outliers():
    rng = np.random.default_rng(3)
    normal = np.array([0.0, -0.6, -0.8])
    points = rng.uniform(-0.3, 0.3, (2000, 3))
    points -= (points @ normal + 0.5)[:, None] * normal  # onto n . X + 0.5 = 0
    clutter = rng.uniform(-0.3, 0.3, (500, 3))
    plane = fit_plane(np.concatenate([points, clutter]))
    assert plane.offset == pytest.approx(0.5, abs=1e-6)
    assert np.allclose(plane.normal, normal, atol=1e-6)
    assert plane.share == pytest.approx(0.8, abs=0.02)


def test_the_refined_uncertainty_adds_the_mask_doubt_and_the_energy_spread():
    depth = np.array([[0.50, 0.50, 0.60]])
    # the table seen through the glass, a hole (filled from its left), the table
    raw = np.array([[0.70, 0.0, 0.60]])
    spread = np.array([[0.03, 0.0, 5.0]])  # the last: looser than its depth, capped there
    mask_prob = np.array([[0.5, 0.75, 1.0]])
    got = refined_uncertainty(depth, spread, raw, mask_prob)
    # doubt 1, 0.5, 0 of the mask times the gap to the raw depth 0.2, 0.2, 0
    np.testing.assert_allclose(got, [[np.hypot(0.03, 0.2), 0.1, 0.60]], rtol=1e-6)
    assert got.dtype == np.float32


def test_the_refined_depth_comes_with_an_uncertainty_on_the_glass_only():
    batch, _ = cylinder_on_table()
    glass = batch["mask"]
    out = ClearGraspBaseline(oracle=True).refine(batch)
    assert out["uncertainty"].shape == out["depth"].shape
    assert bool((out["uncertainty"][glass] > 0).all())
    far = ~torch.from_numpy(ndimage.binary_dilation(glass[0, 0].numpy(), iterations=6))
    assert not out["uncertainty"][0, 0][far].any()  # the table's depth is observed: held by its data term
    assert "uncertainty" not in ClearGraspBaseline(oracle=True, uncertainty_modes=0).refine(batch)
    plain = ClearGraspBaseline(oracle=True).refine(batch, uncertainty=False)  # a training step's: depth alone
    assert "uncertainty" not in plain and torch.equal(plain["depth"], out["depth"])


def test_the_valid_pixels_back_projected_alone_are_the_frame_s_points():
    from transdiff.geometry.camera import backproject, backproject_valid

    K = np.array([[100.0, 0.0, 2.0], [0.0, 50.0, 0.0], [0.0, 0.0, 1.0]])
    depth = np.zeros((3, 5))
    depth[1, 3] = 2.0
    # ((3 - 2) / 100, 1 / 50) x 2
    np.testing.assert_allclose(backproject_valid(depth, K), [[0.02, 0.04, 2.0]])
    rng = np.random.default_rng(0)
    depth = np.where(rng.random((7, 9)) > 0.3, rng.uniform(0.3, 2.0, (7, 9)), 0.0)
    skewed = np.array([[80.0, 3.0, 4.1], [0.0, 70.0, 3.2], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(backproject_valid(depth, skewed), backproject(depth, skewed)[depth > 0])
    near = depth > 1.0
    np.testing.assert_allclose(backproject_valid(depth, skewed, near), backproject(depth, skewed)[near])
