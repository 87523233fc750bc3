"""Time the depth2depth global optimisation (``transdiff.geometry.depth2depth``) at 256x144, 320x240 and 640x480.

Run: ``python benchmarks/bench_globalopt.py [--repeats 7] [--unknown 0.2]``. Prints the median of the repeats per size,
for the automatic solver and the full factorisation, on an analytic scene (spheres before a tilted plane, with the
spheres' interiors, a band of plane beside each sphere and scattered sensor drop-outs deleted), and on ClearGrasp's own
sample when the fixtures are present (``$TRANSDIFF_FIXTURES`` or ``../shared/fixtures`` beside the repository).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
from common import fixtures_dir
from scipy import ndimage

from transdiff.geometry.depth2depth import complete_depth_with_info, sphere_scene

SIZES = ((144, 256), (240, 320), (480, 640))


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


def _median_time(case, solver: str, repeats: int) -> tuple[float, object]:
    raw, normals, weight, K, delete = case
    times, info = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        _, info = complete_depth_with_info(raw, normals, weight, K, delete, solver=solver)
        times.append(time.perf_counter() - start)
    return statistics.median(times), info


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
    args = parser.parse_args(argv)
    repeats = max(5, args.repeats)
    cases: list[tuple[str, tuple]] = [
        (f"synthetic {w}x{h}", synthetic_case(h, w, unknown)) for unknown in args.unknown for h, w in SIZES
    ]
    fixture = fixture_case()
    if fixture is not None:
        cases.append(("ClearGrasp sample 256x144", fixture))
    print(f"depth2depth global optimisation, median of {repeats} solves, {os.cpu_count()} CPUs")
    header = (
        f"{'case':28s} {'unknown':>8s} {'factorised':>10s} {'auto [s]':>9s} {'solver':>7s} {'full [s]':>9s}"
    )
    print(header)
    for name, case in cases:
        raw, delete = case[0], case[4]
        missing = (raw <= 0) if delete is None else (raw <= 0) | delete
        auto_s, info = _median_time(case, "auto", repeats)
        full_s, _ = _median_time(case, "full", repeats)
        print(
            f"{name:28s} {missing.mean():8.1%} {info.n_factorised / info.n_pixels:10.1%} {auto_s:9.3f} "
            f"{info.solver:>7s} {full_s:9.3f}"
        )


if __name__ == "__main__":
    main()
