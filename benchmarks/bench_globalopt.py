"""Time the depth2depth global optimisation (``transdiff.geometry.depth2depth``): the solve, and apart from it the
refined depth's uncertainty (``posterior_std``), before and after the shared-work path.

Run: ``python benchmarks/bench_globalopt.py [--repeats 7] [--unknown 0.2] [--no-pipeline] [--no-solver]``
(``OMP_NUM_THREADS`` sets the BLAS threads that the Lanczos iteration uses; the factorisations use one).

1. Solver: the median of the repeats per size (256x144, 320x240, 640x480), for the automatic solver and the full
   factorisation, on an analytic scene (spheres before a tilted plane, with the spheres' interiors, a band of plane
   beside each sphere and scattered sensor drop-outs deleted), and on ClearGrasp's own sample when the fixtures are
   present (``$TRANSDIFF_FIXTURES`` or ``../shared/fixtures`` beside the repository).
2. Uncertainty: per case the solve (``complete_depth``), the uncertainty as the pipeline computed it before
   (``posterior_std`` at 40 modes, eigenvalues to machine precision: its own input checks and system, its own
   factorisation of the block, the Lanczos iteration) and after (``complete_depth_with_std`` at
   ``ClearGraspBaseline``'s ``uncertainty_modes``, or ``--modes``, and ``depth2depth.MODE_TOL``: what it adds to the solve, the
   block's factorisation shared with the ring solver), and how far the new std is from the old one. The cases are
   the pipeline's last solve on the shipped weights' reference frame and on the real D435 fixture frame
   (``cleargrasp/real-val/d435``), both at 320x240 (their inputs recorded from ``TransDiffPipeline``, skipped with
   ``--no-pipeline`` or when the weights or fixtures are missing), the analytic 320x240 scene and ClearGrasp's
   sample.
"""

from __future__ import annotations

import argparse
import inspect
import os
import statistics
import time
from collections.abc import Callable

import numpy as np
from common import fixtures_dir
from scipy import ndimage

from transdiff.geometry import depth2depth
from transdiff.geometry.depth2depth import (
    Depth2DepthConfig,
    complete_depth,
    complete_depth_with_info,
    complete_depth_with_std,
    sphere_scene,
)

SIZES = ((144, 256), (240, 320), (480, 640))
#: the uncertainty as the pipeline computed it before: 40 modes, eigenvalues to machine precision
BEFORE_MODES, BEFORE_TOL = 40, 0.0
#: the pipeline's calibration of the spread (ClearGraspBaseline's ``uncertainty_residual_std``); it scales the std
#: only, and the timings not at all
RESIDUAL_STD = 1000.0


def synthetic_case(height: int, width: int, unknown: float, seed: int = 0):
    """Raw depth, normals, boundary weight, K and delete mask of a scene with about ``unknown`` pixels missing."""
    rng = np.random.default_rng(seed)
    spheres = ((-0.12, 0.02, 0.75, 0.08), (0.1, -0.04, 0.8, 0.1), (0.02, 0.12, 0.7, 0.06))
    scene = sphere_scene(height, width, spheres=spheres)
    rim = max(2, height // 40)
    delete = ndimage.binary_erosion(scene.sphere_mask, iterations=rim)
    near = ndimage.distance_transform_cdt(~scene.sphere_mask, metric="taxicab") <= max(2, height // 30)
    delete |= (
        near & ~scene.sphere_mask & (np.arange(width)[None, :] % 2 == 0)
    )  # striped band: many hole edges
    # Sensor drop-outs: random small blobs until the requested fraction is missing.
    while delete.mean() < unknown:
        blobs = np.zeros_like(delete)
        blobs.flat[rng.integers(0, delete.size, size=max(1, delete.size // 2000))] = True
        delete |= ndimage.binary_dilation(blobs, iterations=int(rng.integers(1, max(2, height // 40))))
    weight = np.where(scene.occlusion_boundary, 0.0, 1.0)
    return scene.depth, scene.normals, weight, scene.K, delete


def fixture_case():
    """ClearGrasp's sample (256x144) in the library's conventions, or None when the fixtures are absent."""
    folder = fixtures_dir() / "depth2depth"
    if not (folder / "input-depth.png").is_file():
        return None
    import cv2
    import h5py

    raw = cv2.imread(str(folder / "input-depth.png"), cv2.IMREAD_UNCHANGED).astype(np.float64) / 4000.0
    weight = (
        cv2.imread(str(folder / "occlusion-weight.png"), cv2.IMREAD_UNCHANGED).astype(np.float64) / 1000.0
    )
    with h5py.File(folder / "normals.h5", "r") as f:
        h5 = np.asarray(f["result"], dtype=np.float64)
    normals = np.stack([h5[0], -h5[2], h5[1]])
    h = raw.shape[0]
    K = np.array([[185.0, 0.0, 128.0], [0.0, 185.0, h - 1 - 72.0], [0.0, 0.0, 1.0]])
    return raw, normals, weight, K, None


def pipeline_cases() -> list[tuple[str, tuple]]:
    """The inputs of the last solve of ``TransDiffPipeline.from_pretrained()`` (the shipped weights) on their
    reference frame and on the real D435 fixture frame, recorded as the refiner hands them over: (raw, normals,
    boundary weight, K, delete mask, data weight) each. Empty, and says why, when the weights are missing."""
    from transdiff.inference.frames import read_frame
    from transdiff.inference.intrinsics import read_intrinsics
    from transdiff.pipeline import TransDiffPipeline
    from transdiff.pretrained import default_weights

    reference = default_weights() / "reference.npz"
    if not reference.is_file():
        print(f"(no pipeline frames: no {reference})")
        return []
    pipeline = TransDiffPipeline.from_pretrained()
    frames = []
    with np.load(reference) as saved:
        frames.append(("reference frame 320x240", saved["rgb"], saved["raw_depth"], saved["K"]))
    d435 = fixtures_dir() / "cleargrasp" / "real-val" / "d435"
    if (d435 / "camera_intrinsics.yaml").is_file():
        K, size = read_intrinsics(d435 / "camera_intrinsics.yaml")
        frame = read_frame(
            d435 / "000000153-transparent-rgb-img.jpg", d435 / "000000153-transparent-depth-img.exr", K, size
        )
        frames.append(("real D435 frame 320x240", frame.rgb, frame.depth, frame.K))
    else:
        print(f"(no real D435 frame: no {d435})")
    recorded: list[tuple] = []
    original = depth2depth.complete_depth_with_std

    def record(*args, **kwargs):
        recorded.append(args)
        return original(*args, **kwargs)

    depth2depth.complete_depth_with_std = record
    try:
        cases = []
        for name, rgb, raw, K in frames:
            recorded.clear()
            pipeline(rgb, raw, K)
            if not recorded:
                raise RuntimeError("the pipeline's refiner did not call depth2depth.complete_depth_with_std")
            cases.append((name, tuple(recorded[-1]) + (None,) * (6 - len(recorded[-1]))))
    finally:
        depth2depth.complete_depth_with_std = original
    return cases


def _median(fn: Callable[[], object], repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def _median_time(case, solver: str, repeats: int) -> tuple[float, object]:
    raw, normals, weight, K, delete = case
    seconds, (_, info) = _median(
        lambda: complete_depth_with_info(raw, normals, weight, K, delete, solver=solver), repeats
    )
    return seconds, info


def solver_table(cases: list[tuple[str, tuple]], repeats: int) -> None:
    print(f"\n1. solver: median of {repeats} solves")
    print(
        f"{'case':28s} {'unknown':>8s} {'factorised':>10s} {'auto [s]':>9s} {'solver':>7s} {'full [s]':>9s}"
    )
    for name, case in cases:
        raw, delete = case[0], case[4]
        missing = (raw <= 0) if delete is None else (raw <= 0) | delete
        auto_s, info = _median_time(case, "auto", repeats)
        full_s, _ = _median_time(case, "full", repeats)
        print(
            f"{name:28s} {missing.mean():8.1%} {info.n_factorised / info.n_pixels:10.1%} {auto_s:9.3f} "
            f"{info.solver:>7s} {full_s:9.3f}"
        )


def uncertainty_modes() -> int:
    """The pipeline's number of modes: ``ClearGraspBaseline``'s default, its one owner."""
    from transdiff.models.cleargrasp import ClearGraspBaseline

    return inspect.signature(ClearGraspBaseline).parameters["uncertainty_modes"].default


def uncertainty_row(name: str, args: tuple, repeats: int, modes: int) -> None:
    """One case of the uncertainty table: the solve, the uncertainty before (by part) and after, their gap."""
    config = Depth2DepthConfig()
    kwargs = {"residual_std": RESIDUAL_STD}
    solve_s, (depth, info) = _median(lambda: complete_depth_with_info(*args), repeats)
    # before: posterior_std on its own, by part (its own checks and system, factorisation, Lanczos)
    prepare_s, (_, system, block) = _median(lambda: depth2depth._prepare(*args, config), repeats)
    factor_s, factor = _median(lambda: depth2depth._block_factor(system, block), repeats)
    eig_s, old = _median(
        lambda: depth2depth._posterior_std(system, block, RESIDUAL_STD, BEFORE_MODES, BEFORE_TOL, factor),
        repeats,
    )
    before_s, reference = _median(
        lambda: depth2depth.posterior_std(*args, modes=BEFORE_MODES, mode_tol=BEFORE_TOL, **kwargs), repeats
    )
    assert np.array_equal(reference, old)
    # after: what complete_depth_with_std adds to the solve; its Lanczos part alone
    eig_after_s, _ = _median(
        lambda: depth2depth._posterior_std(system, block, RESIDUAL_STD, modes, depth2depth.MODE_TOL, factor),
        repeats,
    )
    both_s, (new_depth, new) = _median(lambda: complete_depth_with_std(*args, modes=modes, **kwargs), repeats)
    assert np.array_equal(new_depth, complete_depth(*args)), "the depth must not change"
    after_s = max(both_s - solve_s, 0.0)
    factor_after_s = 0.0 if info.solver == "ring" else factor_s
    rho = _spearman(new[block], reference[block])
    top = reference >= np.quantile(reference[block], 0.9)
    top_new = new >= np.quantile(new[block], 0.9)
    shared = np.count_nonzero(block & top & top_new) / np.count_nonzero(block & top)
    ratio = np.median(new[block & top] / reference[block & top])
    print(
        f"{name:26s} {block.mean():6.1%} {info.solver:>6s} {solve_s:7.3f} | {prepare_s:7.3f} {factor_s:7.3f} "
        f"{eig_s:7.3f} {before_s:7.3f} | {factor_after_s:7.3f} {eig_after_s:7.3f} {after_s:7.3f} "
        f"{before_s / max(after_s, 1e-9):5.1f}x | {solve_s + before_s:6.3f} -> {both_s:6.3f} | "
        f"{rho:8.4f} {shared:6.3f} {ratio:6.3f}"
    )


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    rank = lambda x: np.argsort(np.argsort(x, kind="stable"), kind="stable")  # noqa: E731
    return float(np.corrcoef(rank(a), rank(b))[0, 1])


def uncertainty_table(cases: list[tuple[str, tuple]], repeats: int, modes: int) -> None:
    print(
        f"\n2. uncertainty: median of {repeats} runs [s]; before = posterior_std at {BEFORE_MODES} modes, tol "
        f"{BEFORE_TOL:g}; after = complete_depth_with_std at {modes} modes, tol {depth2depth.MODE_TOL:g} "
        "(minus the solve)"
    )
    print(
        f"{'case':26s} {'block':>6s} {'solver':>6s} {'solve':>7s} | {'prepare':>7s} {'factor':>7s} {'eigsh':>7s} "
        f"{'before':>7s} | {'factor':>7s} {'eigsh':>7s} {'after':>7s} {'gain':>6s} | {'solve+std':>16s} | "
        f"{'spearman':>8s} {'top10%':>6s} {'ratio':>6s}"
    )
    for name, args in cases:
        uncertainty_row(name, args, repeats, modes)
    print(
        "(block: share of pixels in the block; factor after: 0 where the ring solver's factorisation is shared; "
        "the new std against the old one over the block: rank correlation, share of the old top decile in the new "
        "one, median new / old there)"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--repeats", type=int, default=7, help="solves per case (median reported); at least 5"
    )
    parser.add_argument(
        "--unknown",
        type=float,
        nargs="+",
        default=[0.2],
        help="fractions of missing pixels in the synthetic scene",
    )
    parser.add_argument("--no-pipeline", action="store_true", help="skip the shipped pipeline's frames")
    parser.add_argument("--no-solver", action="store_true", help="skip the solver table (1.)")
    parser.add_argument(
        "--modes",
        type=int,
        default=None,
        help="modes after (default: ClearGraspBaseline's uncertainty_modes)",
    )
    args = parser.parse_args(argv)
    repeats = max(5, args.repeats)
    threads = os.environ.get("OMP_NUM_THREADS", "unset")
    print(f"depth2depth global optimisation, {os.cpu_count()} CPUs, OMP_NUM_THREADS={threads}")
    fixture = fixture_case()
    if not args.no_solver:
        cases: list[tuple[str, tuple]] = [
            (f"synthetic {w}x{h}", synthetic_case(h, w, unknown))
            for unknown in args.unknown
            for h, w in SIZES
        ]
        if fixture is not None:
            cases.append(("ClearGrasp sample 256x144", fixture))
        solver_table(cases, repeats)
    uncertain = [] if args.no_pipeline else pipeline_cases()
    uncertain += [
        (f"synthetic 320x240 {unknown:.0%}", synthetic_case(240, 320, unknown) + (None,))
        for unknown in args.unknown
    ]
    if fixture is not None:
        uncertain.append(("ClearGrasp sample 256x144", fixture + (None,)))
    uncertainty_table(uncertain, repeats, args.modes or uncertainty_modes())


if __name__ == "__main__":
    main()
