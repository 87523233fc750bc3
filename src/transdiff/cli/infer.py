"""``transdiff-infer``: complete the depth of your own RGB-D frames with the shipped weights or a checkpoint.

    transdiff-infer --rgb color.png --depth depth.png --depth-scale 0.001 --intrinsics camera.json \\
        --out completed/ --grasps                                      # the shipped weights (weights/cpu)
    transdiff-infer --checkpoint <transdiff run>/checkpoints/best.ckpt --folder <ClearGrasp folder> --out completed/

One frame writes its files into ``--out``; a folder (ClearGrasp's or TransCG's layout, detected) writes one
sub-folder per frame. The files are listed in :mod:`transdiff.inference.outputs`. Every input (each frame of a
folder too) is checked before the model loads; a bad input (file, unit, intrinsics, checkpoint) exits with status
2 and writes nothing. Each frame's files appear together once all are written, so a run stopped midway keeps the
frames it finished.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from transdiff.grasp.planner import PlannerConfig
from transdiff.inference.api import infer_frame
from transdiff.inference.frames import folder_frames, read_folder_frame, read_frame
from transdiff.inference.intrinsics import intrinsics_from_values, read_intrinsics
from transdiff.inference.outputs import OUTPUT_FORMATS, UNCERTAINTY_MAX, write_frame_outputs
from transdiff.io import DataFormatError, safe_name
from transdiff.models.checkpoint import CheckpointError
from transdiff.pipeline import DEFAULT_IMAGE_SIZE, PipelineSettings, TransDiffPipeline
from transdiff.weights import DEFAULT_WEIGHTS

PROG = "transdiff-infer"
FLAGS = ("fx", "fy", "cx", "cy")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Complete the depth of transparent objects in RGB-D frames with a TransDiff checkpoint.",
        allow_abbrev=False,
    )
    model = parser.add_argument_group("model")
    weights = model.add_mutually_exclusive_group()
    weights.add_argument(
        "--weights", type=Path, default=DEFAULT_WEIGHTS,
        help="a weights folder (python -m transdiff.weights export); default: the shipped %(default)s",
    )  # fmt: skip
    weights.add_argument(
        "--checkpoint",
        help="TransDiff checkpoint (transdiff-train experiment=transdiff), instead of --weights",
    )
    model.add_argument(
        "--priors-checkpoint", help="geometry-priors checkpoint, if not where the TransDiff checkpoint says"
    )
    model.add_argument("--num-inference-steps", type=int, help="DDIM steps (default: the model's)")
    model.add_argument("--num-samples", type=int, help="chains per frame; > 1 gives the uncertainty")
    model.add_argument(
        "--image-size", type=int, nargs=2, metavar=("H", "W"),
        help=f"working resolution (default: the one the checkpoint was trained at, else {DEFAULT_IMAGE_SIZE})",
    )  # fmt: skip
    model.add_argument(
        "--keep-raw-outside-mask",
        action="store_true",
        help="keep the sensor's depth where valid outside the predicted glass mask (ClearGrasp's rule)",
    )
    model.add_argument(
        "--glass-median-px",
        type=int,
        default=0,
        help="a median (odd window, px) of TransDiff's correction of the refined depth over the predicted glass: "
        "removes its speckle and keeps the outline (0: off)",
    )
    model.add_argument("--device", default="cpu", help="torch device (default cpu)")
    model.add_argument(
        "--precision",
        default="32",
        choices=PipelineSettings.PRECISIONS,
        help="bf16: bfloat16 autocast, as bf16-mixed training tests (faster where the CPU/GPU has bf16 units)",
    )
    frames = parser.add_argument_group("input")
    source = frames.add_mutually_exclusive_group(required=True)
    source.add_argument("--rgb", help="colour image (PNG or JPEG)")
    source.add_argument("--folder", help="a folder in ClearGrasp's or TransCG's layout (detected)")
    frames.add_argument("--depth", help="depth registered to --rgb: 16-bit PNG, EXR or NPY")
    frames.add_argument(
        "--depth-scale", type=float, help="metres per stored depth unit (0.001: millimetres); EXR, NPY: 1"
    )
    frames.add_argument("--nan-as-missing", action="store_true", help="treat NaN/inf depth as missing")
    frames.add_argument(
        "--intrinsics", help="camera_intrinsics.yaml (ClearGrasp), .npy 3x3 (TransCG) or .json"
    )
    for flag in FLAGS:
        frames.add_argument(f"--{flag}", type=float, help=f"{flag} in pixels, instead of --intrinsics")
    output = parser.add_argument_group("output")
    output.add_argument("--out", required=True, help="output folder (empty or new)")
    output.add_argument("--overwrite", action="store_true", help="replace the outputs in a non-empty --out")
    output.add_argument(
        "--formats", default=",".join(OUTPUT_FORMATS), help="comma-separated subset of %(default)s"
    )
    output.add_argument(
        "--uncertainty-max",
        type=float,
        default=UNCERTAINTY_MAX,
        help="top of the uncertainty colour scale (m)",
    )
    output.add_argument("--grasps", action="store_true", help="plan antipodal grasps, write grasps.json")
    output.add_argument(
        "--table-plane", type=float, nargs=4, metavar=("A", "B", "C", "D"),
        help="table a x + b y + c z + d = 0 in the camera frame (m); default: the dominant plane of the depth",
    )  # fmt: skip
    output.add_argument(
        "--uncertainty-weight", type=float, default=PlannerConfig.uncertainty_weight,
        help="grasp score penalty per metre of uncertainty at the contacts (default %(default)s, the planner's)",
    )  # fmt: skip
    return parser


def check_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> list[str]:
    """Usage errors (through ``parser.error``, status 2); returns the output formats."""
    formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    unknown = sorted(set(formats) - set(OUTPUT_FORMATS))
    if unknown:
        parser.error(f"--formats: unknown {', '.join(unknown)}; choose from {','.join(OUTPUT_FORMATS)}")
    flags = [getattr(args, flag) is not None for flag in FLAGS]
    if args.folder is not None:
        given = [
            name for name in ("depth", "depth_scale", "intrinsics", *FLAGS) if getattr(args, name) is not None
        ]
        if args.nan_as_missing:
            given.append("nan_as_missing")
        if given:
            parser.error(
                f"--folder reads depth and intrinsics from its layout; drop --{given[0].replace('_', '-')}"
            )
    else:
        if args.depth is None:
            parser.error("--rgb needs --depth")
        if args.intrinsics is not None and any(flags):
            parser.error("pass either --intrinsics or --fx --fy --cx --cy, not both")
        if args.intrinsics is None and not all(flags):
            parser.error(
                "missing intrinsics: pass --intrinsics FILE (.yaml, .npy, .json) or all of --fx --fy --cx --cy"
            )
    if (args.image_size is not None and min(args.image_size) < 1) or (
        args.num_inference_steps is not None and args.num_inference_steps < 1
    ):
        parser.error("--image-size and --num-inference-steps must be positive")
    if args.num_samples is not None and args.num_samples < 1:
        parser.error("--num-samples must be >= 1")
    try:
        device = torch.device(args.device)
    except RuntimeError as error:
        parser.error(f"--device {args.device!r}: {error}")
    if device.type == "cuda" and not torch.cuda.is_available():
        parser.error(f"--device {args.device}: no CUDA device here; use --device cpu")
    if not args.uncertainty_max > 0:
        parser.error("--uncertainty-max must be positive (metres at the top of the colour scale)")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        parser.error(f"--out {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not args.overwrite:
        parser.error(f"--out {out} is not empty: pass another folder, or --overwrite to replace its outputs")
    return formats


def load_pipeline(args: argparse.Namespace) -> TransDiffPipeline:
    """The pipeline of ``--checkpoint``, else of ``--weights``, or a :class:`DataFormatError` that says which
    file goes where."""
    hint = (
        "\n  --checkpoint takes the checkpoint of a TransDiff run (transdiff-train experiment=transdiff), "
        "--priors-checkpoint that of its geometry priors (experiment=priors); without them the weights "
        f"folder --weights (default {DEFAULT_WEIGHTS}) is used"
    )
    for flag, path in (("--checkpoint", args.checkpoint), ("--priors-checkpoint", args.priors_checkpoint)):
        if path is not None and not Path(path).is_file():
            raise DataFormatError(f"{flag} {path}: file does not exist{hint}")
    if args.checkpoint is None and args.priors_checkpoint is not None:
        raise DataFormatError(f"--priors-checkpoint goes with --checkpoint{hint}")
    settings = PipelineSettings(
        num_inference_steps=args.num_inference_steps,
        num_samples=args.num_samples,
        keep_raw_outside_mask=args.keep_raw_outside_mask,
        glass_median_px=args.glass_median_px,
        precision=args.precision,
    )
    try:
        if args.checkpoint is None:
            pipeline = TransDiffPipeline.from_pretrained(args.weights, args.device, settings)
        else:
            pipeline = TransDiffPipeline.from_checkpoint(
                args.checkpoint, args.priors_checkpoint, args.device, settings
            )
    # ValueError: a config that does not build or an option it cannot serve; RuntimeError: weights of another shape
    except (CheckpointError, ValueError, RuntimeError) as error:
        raise DataFormatError(f"cannot load the model: {error}{hint}") from error
    args.image_size = tuple(args.image_size or pipeline.image_size)
    try:
        pipeline.model.latent_size(args.image_size)
    except ValueError as error:
        raise DataFormatError(f"--image-size: {error}") from error
    return pipeline


def intrinsics_from_args(args: argparse.Namespace) -> tuple[np.ndarray, tuple[int, int] | None]:
    """K from ``--intrinsics`` or ``--fx --fy --cx --cy``, and the (H, W) it is for when the file says."""
    if args.intrinsics is not None:
        return read_intrinsics(args.intrinsics)
    return intrinsics_from_values(*(getattr(args, flag) for flag in FLAGS)), None


def _frames(args: argparse.Namespace):
    """``(output folder, frame reader, input description)`` per frame; single frames are read (checked) now."""
    out = Path(args.out)
    if args.folder is None:
        K, size = intrinsics_from_args(args)
        frame = read_frame(args.rgb, args.depth, K, size, args.depth_scale, args.nan_as_missing)
        inputs = {
            "rgb": args.rgb,
            "depth": args.depth,
            "depth_scale": args.depth_scale,
            "intrinsics": args.intrinsics,
        }
        return [(out, lambda: frame, inputs)]
    return [
        (
            out / safe_name(sample_id),
            lambda d=dataset, i=index: read_folder_frame(d, i),
            {"folder": args.folder, "sample_id": sample_id},
        )
        for sample_id, dataset, index in folder_frames(args.folder)
    ]


def run(args: argparse.Namespace, formats: list[str]) -> list[Path]:
    """Read and check the input, load the model, complete and write every frame; returns the output folders."""
    frames = _frames(args)
    if (
        args.folder is not None
    ):  # every frame is checked before anything runs (and read again when its turn comes)
        for _, read, _ in tqdm(frames, desc=f"{PROG}: checking", unit="frame"):
            read()
    pipeline = load_pipeline(args)
    planner = PlannerConfig(uncertainty_weight=args.uncertainty_weight)
    settings = {
        "checkpoint": str(args.checkpoint) if args.checkpoint else None,
        "weights": None if args.checkpoint else str(args.weights),
        "image_size": list(args.image_size),
        **dataclasses.asdict(pipeline.settings),
    }
    written = []
    progress = tqdm(frames, desc=PROG, unit="frame", disable=args.folder is None)
    for directory, read, inputs in progress:
        frame = read()
        result = infer_frame(
            pipeline,
            frame.rgb,
            frame.depth,
            frame.K,
            tuple(args.image_size),
            args.grasps,
            args.table_plane,
            planner,
        )
        files = write_frame_outputs(
            directory, frame, result, formats, settings | {"inputs": inputs}, args.uncertainty_max
        )
        progress.write(f"{PROG}: {frame.name}: {len(files)} files in {directory}")
        written.append(directory)
    return written


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (0 done, 2 bad input or usage, 1 failure while running or writing)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    formats = check_arguments(parser, args)
    logging.basicConfig(level=logging.WARNING, format=f"{PROG}: %(levelname)s: %(message)s")
    try:
        written = run(args, formats)
    except DataFormatError as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    except (OSError, RuntimeError) as error:
        print(f"{PROG}: failed: {type(error).__name__}: {error}", file=sys.stderr)
        return 1
    print(f"{PROG}: outputs of {len(written)} frame(s) in {Path(args.out).resolve()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
