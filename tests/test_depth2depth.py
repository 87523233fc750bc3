"""depth2depth global optimisation: conformance with ClearGrasp's C++ sample, an analytic scene, the fast solver
against the full one, and the errors for bad input (library and CLI)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
from scipy import ndimage

from conftest import FIXTURES, REPO
from transdiff.cli.depth2depth import main
from transdiff.geometry import depth2depth
from transdiff.geometry.depth2depth import (
    _assemble_system,
    complete_depth,
    complete_depth_with_info,
    complete_depth_with_std,
    posterior_std,
    sphere_scene,
)

SAMPLE = FIXTURES / "depth2depth"
# The arguments ClearGrasp documents for its sample.
SAMPLE_ARGS = ["-xres", "256", "-yres", "144", "-fx", "185", "-fy", "185", "-cx", "128", "-cy", "72"]
WEIGHT_ARGS = ["-inertia_weight", "1000", "-smoothness_weight", "0.001", "-tangent_weight", "1"]


@pytest.fixture(scope="module")
def sample() -> Path:
    if not (SAMPLE / "expected-output-depth.png").is_file():
        pytest.skip(
            f"depth2depth fixture not found at {SAMPLE} (set TRANSDIFF_FIXTURES to the fixtures folder)"
        )
    return SAMPLE


def _run_sample(sample: Path, out: Path, intrinsics: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    argv = [str(sample / "input-depth.png"), str(out), *intrinsics, *WEIGHT_ARGS]
    argv += ["-input_normals", str(sample / "normals.h5")]
    argv += ["-input_tangent_weight", str(sample / "occlusion-weight.png")]
    assert main(argv) == 0
    raw = cv2.imread(str(sample / "input-depth.png"), cv2.IMREAD_UNCHANGED).astype(np.int64)
    expected = cv2.imread(str(sample / "expected-output-depth.png"), cv2.IMREAD_UNCHANGED).astype(np.int64)
    got = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert got.dtype == np.uint16 and got.shape == expected.shape
    return raw, expected, got.astype(np.int64)


# ---------------------------------------------------------------------------------------------------- conformance


def test_cli_reproduces_cleargrasp_sample(sample: Path, tmp_path: Path) -> None:
    raw, expected, got = _run_sample(sample, tmp_path / "out.png", SAMPLE_ARGS)
    filled = (raw == 0) & (expected > 0)
    error_mm = np.abs(got - expected)[filled] / 4.0  # 4000 units per metre
    assert filled.sum() > 10_000
    assert error_mm.mean() < 1.0, (
        f"mean {error_mm.mean():.3f} mm, max {error_mm.max():.2f} mm"
    )  # measured 0.21


def test_cli_matches_cleargrasp_sample_exactly_with_its_effective_intrinsics(
    sample: Path, tmp_path: Path
) -> None:
    """With fx 186, fy 184, cx 129, cy 74 (what the sample's output was evidently computed with; a least-squares
    fit of the four lands on these integers), every pixel matches the C++ output. That pins down the conventions:
    rows flipped, cy from the bottom row, normal (h5[0], h5[2], -h5[1]), n_p and B_p per ordered pair, the fx factor,
    and truncation on output."""
    intrinsics = ["-xres", "256", "-yres", "144", "-fx", "186", "-fy", "184", "-cx", "129", "-cy", "74"]
    _, expected, got = _run_sample(sample, tmp_path / "out.png", intrinsics)
    assert np.mean(got == expected) > 0.999  # 100 % here; a pixel at a truncation step may flip elsewhere
    assert np.abs(got - expected).max() <= 1


# ------------------------------------------------------------------------------------------------ analytic scene


def _holes(scene, height: int) -> dict[str, np.ndarray]:
    """Holes bounded by one surface: the sphere's interior (a rim of its depth kept), a band of plane beside the
    sphere, and a sensor drop-out on the plane."""
    sphere, plane = scene.sphere_mask, ~scene.sphere_mask
    v, u = np.indices(sphere.shape)
    near = ndimage.distance_transform_cdt(plane, metric="taxicab") <= height // 20
    return {
        "sphere": ndimage.binary_erosion(sphere, iterations=height // 30),
        "plane beside sphere": plane & near & (u > u[sphere].mean()),
        "sensor drop-out": plane
        & ((v - 0.8 * height) ** 2 + (u - 0.2 * v.shape[1]) ** 2 < (0.1 * height) ** 2),
    }


def test_analytic_scene_holes_filled_to_within_a_millimetre() -> None:
    """Exact normals, B = 0 on the occlusion boundary (both sides, as ClearGrasp's predicted boundaries are) and 1
    elsewhere: every hole comes back to within 1 mm (measured: sphere 0.044 mm mean / 0.057 mm max, plane 0)."""
    height = 120
    scene = sphere_scene(height, 160)
    holes = _holes(scene, height)
    delete = np.logical_or.reduce(list(holes.values()))
    weight = np.where(scene.occlusion_boundary, 0.0, 1.0)
    depth = complete_depth(scene.depth, scene.normals, weight, scene.K, delete)
    assert depth.dtype == np.float32
    error = np.abs(depth - scene.depth)
    for name, hole in holes.items():
        assert hole.sum() > 100, name
        assert error[hole].max() < 1e-3, f"{name}: max {error[hole].max() * 1e3:.3f} mm"
    assert error[holes["sphere"]].mean() < 2e-4
    assert error[~delete].max() < 1e-4  # observed pixels barely move when normals agree with them


def test_analytic_scene_without_boundary_cut_smooths_over_the_occlusion() -> None:
    """With B = 1 across the occlusion, the plane beside the sphere is pulled towards the sphere (measured 13 cm).

    (Deleting the whole silhouette is ill-posed for this energy: the tangent term fixes the sphere's shape only up to
    a scale about the camera, so with the boundary cut nothing ties its depth, and without it the sphere is pulled
    10-30 cm towards the plane. depth2depth needs raw depth or a contact edge on each object.)"""
    height = 120
    scene = sphere_scene(height, 160)
    holes = _holes(scene, height)
    delete = np.logical_or.reduce(list(holes.values()))
    depth = complete_depth(scene.depth, scene.normals, np.ones(delete.shape), scene.K, delete)
    band = holes["plane beside sphere"]
    assert np.mean(scene.depth[band] - depth[band]) > 0.05


# ------------------------------------------------------------------------------------------------ posterior spread


def _floating_sphere():
    """A sphere in front of a plane, its silhouette deleted and ringed by B = 0.01: nothing fixes its scale."""
    scene = sphere_scene(60, 80)
    weight = np.where(scene.occlusion_boundary, 0.0, 1.0).clip(0.01)
    return scene, weight


def test_posterior_spread_is_large_where_nothing_holds_the_surface() -> None:
    scene, weight = _floating_sphere()
    glass = scene.sphere_mask
    free = posterior_std(scene.depth, scene.normals, weight, scene.K, glass, residual_std=1.0, modes=40)
    # ten of its pixels kept as weak data (the sensor's hits on a glass) fix its scale
    v, u = np.nonzero(glass)
    pick = np.random.default_rng(0).choice(len(v), 10, replace=False)
    hits = np.zeros_like(glass)
    hits[v[pick], u[pick]] = True
    held = posterior_std(
        scene.depth, scene.normals, weight, scene.K, glass & ~hits, np.where(hits, 0.3, 1.0), residual_std=1.0,
        modes=40,
    )  # fmt: skip
    assert free.dtype == np.float32 and free.shape == glass.shape
    assert np.median(free[glass]) > 10 * np.median(held[glass])  # measured 20x
    ring = ndimage.binary_dilation(glass, iterations=2)
    assert not free[~ring].any()  # beyond the ring the data term pins the depth: no spread reported
    scaled = posterior_std(scene.depth, scene.normals, weight, scene.K, glass, residual_std=1000.0, modes=40)
    np.testing.assert_allclose(scaled, 1000.0 * free, rtol=1e-4)
    again = posterior_std(scene.depth, scene.normals, weight, scene.K, glass, residual_std=1.0, modes=40)
    np.testing.assert_array_equal(again, free)  # Lanczos from a seeded start: the same frame, the same spread


def test_posterior_spread_from_few_modes_matches_the_exact_inverse() -> None:
    """The 40 lowest modes carry the variance of a floating surface: within 1% of diag(M^-1) (388 unknowns)."""
    scene, weight = _floating_sphere()
    glass = scene.sphere_mask
    spread = posterior_std(scene.depth, scene.normals, weight, scene.K, glass, residual_std=1.0, modes=40)
    observed = np.where(glass, 0.0, scene.depth)
    system = _assemble_system(
        observed, np.ones_like(observed), scene.normals, weight, scene.K, 1000.0, 0.001, 1.0
    )
    block = ndimage.binary_dilation(glass, structure=ndimage.generate_binary_structure(2, 1), iterations=2)
    exact = np.sqrt(np.diag(np.linalg.inv(system.matrix(block).toarray())))
    assert block.sum() > 2 * 40 + 1  # the Lanczos path, not the small-block exact one
    ratio = spread[block] / exact
    assert ratio.max() < 1.0 + 1e-4  # a truncated sum of positive terms never exceeds the exact variance
    assert np.median(ratio[glass[block]]) > 0.99


def test_posterior_spread_rejects_bad_settings() -> None:
    scene, weight = _floating_sphere()
    args = (scene.depth, scene.normals, weight, scene.K, scene.sphere_mask)
    for bad in ({"residual_std": 0.0, "modes": 40}, {"modes": 0}, {"modes": 40, "mode_tol": -1e-3}):
        with pytest.raises(ValueError, match="residual_std must be > 0, modes >= 1 and mode_tol >= 0"):
            posterior_std(*args, **({"residual_std": 1.0} | bad))
        with pytest.raises(ValueError, match="residual_std must be > 0, modes >= 1 and mode_tol >= 0"):
            complete_depth_with_std(*args, **({"residual_std": 1.0} | bad))
    with pytest.raises(
        TypeError, match="modes"
    ):  # no default of its own: the caller's (the pipeline's) count
        posterior_std(*args, residual_std=1.0)


@pytest.mark.parametrize("solver", ["auto", "full"])
def test_depth_and_spread_at_once_are_the_two_calls_with_one_factorisation_less(monkeypatch, solver) -> None:
    """complete_depth_with_std: the depth of complete_depth and the spread of posterior_std bit for bit; where
    the ring solver runs, its factorisation of the block is the spread's too (one factorisation, not two)."""
    scene, weight = _floating_sphere()
    glass = scene.sphere_mask
    v, u = np.nonzero(glass)
    hits = np.zeros_like(glass)
    hits[v[::40], u[::40]] = True
    args = (scene.depth, scene.normals, weight, scene.K, glass & ~hits, np.where(hits, 0.3, 1.0))
    settings = {"residual_std": 1.0, "modes": 40, "solver": solver}
    factorised = []
    real = depth2depth._factorise
    monkeypatch.setattr(depth2depth, "_factorise", lambda m: factorised.append(m.shape[0]) or real(m))
    depth, spread = complete_depth_with_std(*args, **settings)
    shared = list(factorised)
    factorised.clear()
    alone = complete_depth(*args, solver=solver)
    separate = posterior_std(*args, **settings)
    _, info = complete_depth_with_info(*args, solver=solver)
    assert depth.dtype == spread.dtype == np.float32
    np.testing.assert_array_equal(depth, alone)
    np.testing.assert_array_equal(spread, separate)
    cross = ndimage.generate_binary_structure(2, 1)
    block = int(np.count_nonzero(ndimage.binary_dilation(glass, structure=cross, iterations=2)))
    assert info.solver == ("ring" if solver == "auto" else "full")
    if info.solver == "ring":
        assert shared == [info.n_factorised] and factorised[:2] == [info.n_factorised] * 2
    else:  # the full system for the depth, the block for the spread: nothing to share
        assert sorted(shared) == sorted(factorised[:2]) == [block, info.n_factorised]


# ------------------------------------------------------------------------------------------ ring solve == full solve


def _sample_case(sample: Path):
    raw = cv2.imread(str(sample / "input-depth.png"), cv2.IMREAD_UNCHANGED) / 4000.0
    weight = cv2.imread(str(sample / "occlusion-weight.png"), cv2.IMREAD_UNCHANGED) / 1000.0
    with h5py.File(sample / "normals.h5", "r") as f:
        h5 = np.asarray(f["result"])
    K = np.array([[185.0, 0.0, 128.0], [0.0, 185.0, 71.0], [0.0, 0.0, 1.0]])
    return raw, np.stack([h5[0], -h5[2], h5[1]]), weight, K


def test_ring_solve_agrees_with_full_solve_on_analytic_scene() -> None:
    scene = sphere_scene(120, 160, spheres=((-0.1, 0.0, 0.75, 0.07), (0.08, 0.03, 0.7, 0.08)))
    rng = np.random.default_rng(0)
    delete = ndimage.binary_erosion(scene.sphere_mask, iterations=3) | (rng.random(scene.depth.shape) < 0.02)
    weight = np.ones(
        delete.shape
    )  # no cut: observed pixels at the occlusion move by up to ~1 cm, a hard case
    full, _ = complete_depth_with_info(scene.depth, scene.normals, weight, scene.K, delete, solver="full")
    ring, info = complete_depth_with_info(scene.depth, scene.normals, weight, scene.K, delete, solver="ring")
    assert info.solver == "ring" and info.n_factorised < 0.6 * info.n_pixels
    assert np.abs(full - scene.depth).max() > 1e-3  # the observed pixels do move in the full solve
    assert np.abs(ring - full).max() < 1e-7


def test_a_warm_start_gives_the_same_depth_in_fewer_iterations() -> None:
    """The refiner's second solve (its outlying weak data dropped) starts from its first: the full solve's
    answer to 1e-7 m, as from the observed depth, in fewer outer iterations (measured 8 against 12 at this
    focal length, where the tangent term weighs as at 640x480); a start of another shape is refused."""
    spheres = ((-0.1, 0.0, 0.75, 0.07), (0.08, 0.03, 0.7, 0.08))
    scene = sphere_scene(120, 160, spheres=spheres, focal=600.0)
    rng = np.random.default_rng(1)
    delete = ndimage.binary_erosion(scene.sphere_mask, iterations=3) | (rng.random(scene.depth.shape) < 0.02)
    weight = np.ones(delete.shape)
    hints = scene.sphere_mask & ~delete & (rng.random(delete.shape) < 0.5)
    first = complete_depth(scene.depth, scene.normals, weight, scene.K, delete, np.where(hints, 0.3, 1.0))
    v, u = np.nonzero(hints)
    dropped = np.zeros_like(hints)
    dropped[v[:5], u[:5]] = True
    args = (
        scene.depth,
        scene.normals,
        weight,
        scene.K,
        delete | dropped,
        np.where(hints & ~dropped, 0.3, 1.0),
    )
    full, _ = complete_depth_with_info(*args, solver="full")
    cold, cold_info = complete_depth_with_info(*args, solver="ring")
    warm, warm_info = complete_depth_with_info(*args, initial=first, solver="ring")
    assert warm_info.solver == cold_info.solver == "ring"
    assert np.abs(warm - full).max() < 1e-7 and np.abs(cold - full).max() < 1e-7
    assert warm_info.outer_iterations < cold_info.outer_iterations
    with pytest.raises(ValueError, match="initial"):
        complete_depth(*args, initial=first[1:])


def test_ring_solve_agrees_with_full_solve_on_cleargrasp_sample(sample: Path) -> None:
    raw, normals, weight, K = _sample_case(sample)
    full, _ = complete_depth_with_info(raw, normals, weight, K, solver="full")
    ring, info = complete_depth_with_info(raw, normals, weight, K, solver="ring")
    assert info.solver == "ring"
    assert np.abs(ring - full).max() < 1e-7


def test_auto_falls_back_to_full_solve_when_data_term_is_weak(sample: Path) -> None:
    raw, normals, weight, K = _sample_case(sample)
    depth, info = complete_depth_with_info(raw, normals, weight, K, inertia_weight=30.0)
    assert info.solver == "full" and np.isfinite(depth).all()


# ---------------------------------------------------------------------------------------------------- bad input


def _good():
    scene = sphere_scene(24, 32)
    return dict(
        raw_depth=scene.depth,
        normals=scene.normals,
        boundary_weight=np.ones((24, 32)),
        K=scene.K,
        delete_mask=None,
    )


def _with(**changes):
    args = _good()
    args.update(changes)
    return args


BAD_INPUTS = {
    "depth not 2-D": (lambda: _with(raw_depth=np.ones((24, 32, 1))), "raw_depth must be an \\(H, W\\)"),
    "depth NaN": (lambda: _with(raw_depth=np.where(np.eye(24, 32) > 0, np.nan, 1.0)), "NaN.*mark missing"),
    "depth negative": (lambda: _with(raw_depth=-np.ones((24, 32))), ">= 0"),
    "depth in millimetres": (lambda: _with(raw_depth=np.full((24, 32), 800.0)), "millimetres.*depth / 1000"),
    "no observed depth": (lambda: _with(raw_depth=np.zeros((24, 32))), "no observed depth"),
    "all deleted": (lambda: _with(delete_mask=np.ones((24, 32), dtype=bool)), "no observed depth"),
    "normals channels last": (lambda: _with(normals=np.zeros((24, 32, 3))), "channels last"),
    "normals wrong size": (lambda: _with(normals=np.zeros((3, 12, 16))), "normals must have shape"),
    "normals NaN": (lambda: _with(normals=np.full((3, 24, 32), np.nan)), "normals contain NaN"),
    "normals not unit": (lambda: _with(normals=_good()["normals"] * 0.5 + 0.5), "unit vectors"),
    "normals facing away": (lambda: _with(normals=-_good()["normals"]), "point away from the camera"),
    "weight wrong size": (
        lambda: _with(boundary_weight=np.ones((24, 31))),
        "boundary_weight must have shape",
    ),
    "weight x1000": (lambda: _with(boundary_weight=np.full((24, 32), 999.0)), "divide it by 1000"),
    "K not 3x3": (lambda: _with(K=np.eye(2)), "3x3"),
    "K zero focal": (lambda: _with(K=np.diag([0.0, 1.0, 1.0])), "positive focal"),
    "mask wrong size": (
        lambda: _with(delete_mask=np.zeros((2, 2), dtype=bool)),
        "delete_mask must have shape",
    ),
    "mask not bool": (lambda: _with(delete_mask=np.zeros((24, 32))), "boolean"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_raises_clear_error(case: str) -> None:
    make, message = BAD_INPUTS[case]
    with pytest.raises(ValueError, match=message):
        complete_depth(**make())


@pytest.mark.parametrize(
    ("weights", "message"),
    [
        ({"inertia_weight": 0.0}, "inertia_weight must be finite and > 0"),
        ({"smoothness_weight": -1.0}, "smoothness_weight"),
        ({"tangent_weight": float("nan")}, "tangent_weight"),
        ({"solver": "cg"}, "solver must be"),
    ],
)
def test_bad_weights_raise(weights: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        complete_depth(**_good(), **weights)


def test_singular_system_is_reported() -> None:
    args = _good()
    args["normals"] = np.zeros_like(args["normals"])  # no tangent term
    args["delete_mask"] = np.zeros((24, 32), dtype=bool)
    args["delete_mask"][5:10, 5:10] = True
    with pytest.raises(ValueError, match="smoothness_weight > 0"):
        complete_depth(**args, smoothness_weight=0.0, solver="full")


@pytest.fixture
def small_files(tmp_path: Path) -> dict[str, Path]:
    scene = sphere_scene(24, 32)
    raw = np.where(ndimage.binary_erosion(scene.sphere_mask), 0.0, scene.depth)
    files = {"depth": tmp_path / "in.png", "weight": tmp_path / "w.png", "normals": tmp_path / "n.h5"}
    cv2.imwrite(str(files["depth"]), np.round(raw * 4000).astype(np.uint16))
    weight = np.where(scene.occlusion_boundary, 1, 999).astype(
        np.uint16
    )  # ClearGrasp clamps B x 1000 to 1..999
    cv2.imwrite(str(files["weight"]), weight)
    n = scene.normals  # OpenCV frame -> ClearGrasp's h5 layout: h5 = (n_x, n_z, -n_y)
    with h5py.File(files["normals"], "w") as f:
        f["result"] = np.stack([n[0], n[2], -n[1]]).astype(np.float32)
    return files


def _cli(files: dict[str, Path], out: Path, *extra: str, **replace: str) -> list[str]:
    paths = {key: str(value) for key, value in files.items()} | replace
    return [paths["depth"], str(out), "-xres", "32", "-yres", "24", "-fx", "28.8", "-fy", "28.8", "-cx", "15.5",
            "-cy", "11.5", "-input_normals", paths["normals"], "-input_tangent_weight", paths["weight"], *extra]  # fmt: skip


def test_cli_converts_formats_like_the_library(small_files: dict[str, Path], tmp_path: Path) -> None:
    """The CLI (ClearGrasp's h5 frame, cy from the bottom row, PNG scales) gives what the library gives in OpenCV
    conventions, truncated to uint16; and no temporary file is left behind."""
    out = tmp_path / "out.png"
    assert main(_cli(small_files, out)) == 0
    got = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    scene = sphere_scene(24, 32)
    raw = cv2.imread(str(small_files["depth"]), cv2.IMREAD_UNCHANGED) / 4000.0
    weight = cv2.imread(str(small_files["weight"]), cv2.IMREAD_UNCHANGED) / 1000.0
    normals = scene.normals.astype(np.float32).astype(np.float64)  # as stored in the h5
    depth, _ = complete_depth_with_info(raw, normals, weight, scene.K)
    np.testing.assert_array_equal(got, np.trunc(depth * 4000).astype(np.uint16))
    assert np.abs(got / 4000.0 - scene.depth).max() < 0.01
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


@pytest.mark.parametrize(
    ("extra", "replace", "message"),
    [
        ((), {"depth": "missing.png"}, "does not exist"),
        ((), {"normals": "missing.h5"}, "normals file .* does not exist"),
        ((), {"normals": "PNG"}, "not a readable HDF5"),
        ((), {"weight": "H5"}, "not a readable PNG"),
        (("-xres", "40"), {}, "is 32x24 \\(width x height\\), but -xres 40"),
        (("-inertia_weight", "0"), {}, "inertia_weight must be finite and > 0"),
    ],
)
def test_cli_bad_input_exits_nonzero_and_writes_nothing(
    small_files: dict[str, Path], tmp_path: Path, capsys, extra: tuple[str, ...], replace: dict, message: str
) -> None:
    aliases = {"PNG": str(small_files["depth"]), "H5": str(small_files["normals"])}
    replace = {key: aliases.get(value, str(tmp_path / value)) for key, value in replace.items()}
    out = tmp_path / "out.png"
    assert main(_cli(small_files, out, *extra, **replace)) == 1
    err = capsys.readouterr().err
    assert "transdiff-depth2depth: error:" in err
    assert re.search(message, err), err
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out.png")] == []  # no temporary left


def test_cli_rejects_mismatched_files(small_files: dict[str, Path], tmp_path: Path, capsys) -> None:
    cv2.imwrite(str(tmp_path / "w_small.png"), np.full((12, 16), 999, dtype=np.uint16))
    cv2.imwrite(str(tmp_path / "w_8bit.png"), np.full((24, 32), 255, dtype=np.uint8))
    with h5py.File(tmp_path / "n_other.h5", "w") as f:
        f["normals"] = np.zeros((3, 24, 32))
    cases = {
        "w_small.png": ("weight", "is 16x12, the input depth is 32x24"),
        "w_8bit.png": ("weight", "single-channel 16-bit"),
        "n_other.h5": ("normals", "no dataset 'result'"),
    }
    for name, (key, message) in cases.items():
        assert main(_cli(small_files, tmp_path / "out.png", **{key: str(tmp_path / name)})) == 1
        assert message in capsys.readouterr().err
    assert main(_cli(small_files, tmp_path / "out.jpg")) == 1
    assert "must be a .png" in capsys.readouterr().err
    assert main(_cli(small_files, tmp_path / "no" / "out.png")) == 1
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "out.png").exists()


def test_cli_failed_run_keeps_previous_output(small_files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "out.png"
    out.write_bytes(b"previous")
    cv2.imwrite(
        str(small_files["depth"]), np.zeros((24, 32), dtype=np.uint16)
    )  # no observed depth: solve fails
    assert main(_cli(small_files, out)) == 1
    assert out.read_bytes() == b"previous"


def test_cli_module_exit_status(tmp_path: Path) -> None:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO / "src"), os.environ.get("PYTHONPATH", "")]))
    argv = [
        sys.executable,
        "-m",
        "transdiff.cli.depth2depth",
        str(tmp_path / "none.png"),
        str(tmp_path / "o.png"),
    ]
    argv += ["-fx", "1", "-fy", "1", "-cx", "0", "-cy", "0"]
    proc = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=60)
    assert proc.returncode == 1 and "does not exist" in proc.stderr
    proc = subprocess.run(argv[:4], capture_output=True, text=True, env=env, timeout=60)
    assert proc.returncode == 2 and "required" in proc.stderr


def test_a_focused_spread_is_the_glass_regions_given_the_rest_and_zero_elsewhere() -> None:
    """``focus`` around one of two floating spheres: the spread of its pixels given all others, no more than
    their marginal spread and still large (nothing holds that sphere); nothing outside the focus."""
    scene = sphere_scene(60, 100, spheres=((-0.12, 0.0, 0.7, 0.06), (0.12, 0.0, 0.7, 0.06)))
    weight = np.where(scene.occlusion_boundary, 0.0, 1.0).clip(0.01)
    glass = scene.sphere_mask
    left = glass & (np.arange(100) < 50)[None, :]
    focus = ndimage.binary_dilation(left, iterations=3)
    args = (scene.depth, scene.normals, weight, scene.K, glass)
    whole = posterior_std(*args, residual_std=1.0, modes=40)
    focused = posterior_std(*args, residual_std=1.0, modes=40, focus=focus)
    assert not focused[~focus].any()
    # exactly, a conditional spread is at most the marginal one; the whole frame's 40 modes are shared by two
    # spheres and miss a little of each one's (measured <= 1%), the focused ones all go to one
    assert (focused[left] <= whole[left] * 1.03).all()
    assert np.median(focused[left]) > 0.5 * np.median(whole[left])  # the sphere floats on its own
    np.testing.assert_array_equal(
        posterior_std(*args, residual_std=1.0, modes=40, focus=np.ones_like(glass)), whole
    )
    with pytest.raises(ValueError, match="focus"):
        posterior_std(*args, residual_std=1.0, modes=40, focus=focus[:-1])
