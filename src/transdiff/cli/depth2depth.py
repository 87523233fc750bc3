"""``transdiff-depth2depth``: drop-in for ClearGrasp's ``depth2depth`` program (same options, same file formats).

    transdiff-depth2depth input.png output.png -xres 256 -yres 144 -fx 185 -fy 185 -cx 128 -cy 72 \\
        -inertia_weight 1000 -smoothness_weight 0.001 -tangent_weight 1 \\
        -input_normals normals.h5 -input_tangent_weight occlusion-weight.png

Formats, as the C++ program reads and writes them: depth PNGs are uint16 metres x 4000 (0 = missing), written by
truncation; ``-input_normals`` is an HDF5 file whose dataset ``result`` is (3, H, W) float in ClearGrasp's frame;
``-input_tangent_weight`` is a uint16 PNG of ``B x 1000``. The program works with image rows flipped (y up), so its
``-cy`` counts from the bottom row: the OpenCV principal point is ``yres - 1 - cy``; its normal is
``(h5[0], h5[2], -h5[1])`` with y up and z toward the camera, i.e. ``(h5[0], -h5[2], h5[1])`` in the OpenCV frame.
The output is written to a temporary file beside ``output.png`` and renamed, so a failure leaves no partial file.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import get_args

import numpy as np

from transdiff.geometry.depth2depth import Depth2DepthConfig, Solver, complete_depth_with_info
from transdiff.io import DataFormatError, read_png, write_image

PROG = "transdiff-depth2depth"
DEPTH_SCALE = 4000.0  # uint16 units per metre in ClearGrasp's depth PNGs
WEIGHT_SCALE = 1000.0  # uint16 units per unit of B in its weight PNG


class InputError(Exception):
    """A file that is missing, unreadable or inconsistent with the options; reported without a traceback."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Complete a depth image from surface normals and occlusion weights (depth2depth, ClearGrasp).",
        allow_abbrev=False,
    )
    parser.add_argument("input", help="raw depth PNG, uint16, metres x 4000, 0 = missing")
    parser.add_argument("output", help="completed depth PNG to write (uint16, metres x 4000)")
    parser.add_argument("-xres", type=int, help="image width; checked against the input when given")
    parser.add_argument("-yres", type=int, help="image height; checked against the input when given")
    parser.add_argument("-fx", type=float, required=True, help="focal length in pixels, x")
    parser.add_argument("-fy", type=float, required=True, help="focal length in pixels, y")
    parser.add_argument(
        "-cx", type=float, required=True, help="principal point x (pixels from the left column)"
    )
    parser.add_argument(
        "-cy", type=float, required=True, help="principal point y (pixels from the BOTTOM row)"
    )
    parser.add_argument(
        "-inertia_weight",
        type=float,
        default=Depth2DepthConfig.inertia_weight,
        help="data term weight (default %(default)g)",
    )
    parser.add_argument(
        "-smoothness_weight",
        type=float,
        default=Depth2DepthConfig.smoothness_weight,
        help="smoothness weight (default %(default)g)",
    )
    parser.add_argument(
        "-tangent_weight",
        type=float,
        default=Depth2DepthConfig.tangent_weight,
        help="normal (tangent) term weight (default %(default)g)",
    )
    parser.add_argument(
        "-input_normals", help="HDF5 normals, dataset 'result' (3, H, W); no tangent term without"
    )
    parser.add_argument("-input_tangent_weight", help="uint16 PNG of B x 1000 (default: B = 1 everywhere)")
    parser.add_argument(
        "-solver",
        choices=get_args(Solver),
        default=Depth2DepthConfig.solver,
        help="transdiff extension (default %(default)s)",
    )
    parser.add_argument("-v", action="store_true", help="print what was solved and how long it took")
    return parser


def _read_png(path: str, what: str) -> np.ndarray:
    try:
        return read_png(path, np.uint16)
    except DataFormatError as error:
        raise InputError(f"{what}: {error} (a single-channel 16-bit PNG)") from error


def _read_normals(path: str, shape: tuple[int, int]) -> np.ndarray:
    """ClearGrasp's h5 normals, (3, H, W), converted to the OpenCV camera frame."""
    import h5py

    file = Path(path)
    if not file.is_file():
        raise InputError(f"normals file {path!r} does not exist")
    try:
        with h5py.File(file, "r") as f:
            if "result" not in f:
                raise InputError(
                    f"normals file {path!r} has no dataset 'result' (it has: {sorted(f.keys())})"
                )
            h5 = np.asarray(f["result"], dtype=np.float64)
    except OSError as exc:
        raise InputError(f"normals file {path!r} is not a readable HDF5 file ({exc})") from exc
    if h5.shape != (3, *shape):
        raise InputError(f"normals in {path!r} have shape {h5.shape}, expected (3, {shape[0]}, {shape[1]})")
    # The program's normal is (h5[0], h5[2], -h5[1]) with x right, y up, z toward the camera; OpenCV negates y, z.
    return np.stack([h5[0], -h5[2], h5[1]])


def run(args: argparse.Namespace) -> str:
    """Read, solve, write; returns a one-line summary. Raises InputError / ValueError on bad input."""
    output = Path(args.output)
    if output.suffix.lower() != ".png":
        raise InputError(f"output {args.output!r} must be a .png file (uint16 depth, metres x 4000)")
    if not output.parent.is_dir():
        raise InputError(f"output directory {str(output.parent)!r} does not exist")
    raw = _read_png(args.input, "input depth")
    h, w = raw.shape
    for option, given, actual in (("-xres", args.xres, w), ("-yres", args.yres, h)):
        if given is not None and given != actual:
            raise InputError(
                f"input depth {args.input!r} is {w}x{h} (width x height), but {option} {given} was given"
            )
    if args.input_normals is not None:
        normals = _read_normals(args.input_normals, (h, w))
    else:
        normals = np.zeros((3, h, w))  # no normal anywhere: the tangent term drops out
    if args.input_tangent_weight is not None:
        weight_png = _read_png(args.input_tangent_weight, "tangent weight")
        if weight_png.shape != (h, w):
            raise InputError(
                f"tangent weight {args.input_tangent_weight!r} is {weight_png.shape[1]}x{weight_png.shape[0]}, "
                f"the input depth is {w}x{h}"
            )
        if weight_png.max() > WEIGHT_SCALE:
            raise InputError(
                f"tangent weight {args.input_tangent_weight!r} has values up to {weight_png.max()}; it must hold "
                f"B x {WEIGHT_SCALE:g} with B in [0, 1]"
            )
        weight = weight_png.astype(np.float64) / WEIGHT_SCALE
    else:
        weight = np.ones((h, w))
    # The program's rows run bottom-up: its cy counts from the bottom row.
    K = np.array([[args.fx, 0.0, args.cx], [0.0, args.fy, (h - 1) - args.cy], [0.0, 0.0, 1.0]])
    depth, info = complete_depth_with_info(
        raw.astype(np.float64) / DEPTH_SCALE,
        normals,
        weight,
        K,
        inertia_weight=args.inertia_weight,
        smoothness_weight=args.smoothness_weight,
        tangent_weight=args.tangent_weight,
        solver=args.solver,
    )
    # Truncation, like the C++ program's float-to-integer conversion.
    write_image(output, np.clip(np.trunc(depth * DEPTH_SCALE), 0, 65535).astype(np.uint16))
    return (
        f"{w}x{h}, {info.n_unknown} missing pixels, {info.solver} solve of {info.n_factorised} pixels, "
        f"{info.outer_iterations} iteration(s), {info.seconds:.3f} s -> {args.output}"
    )


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 1 bad input or failed solve, 2 bad usage)."""
    args = build_parser().parse_args(argv)
    try:
        summary = run(args)
    except (InputError, ValueError, RuntimeError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    if args.v:
        print(f"{PROG}: {summary}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
