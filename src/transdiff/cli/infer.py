"""``transdiff-infer``: complete the depth of your own RGB-D frames with the shipped weights or a checkpoint.

    transdiff-infer --rgb color.png --depth depth.png --depth-scale 0.001 --intrinsics camera.json \\
        --out completed/ --grasps                                      # the shipped weights (weights/cpu)
    transdiff-infer --checkpoint <transdiff run>/checkpoints/best.ckpt --folder <ClearGrasp folder> --out completed/

One frame writes its files into ``--out``; a folder (ClearGrasp's or TransCG's layout, detected) writes one
sub-folder per frame. The files are listed in :mod:`transdiff.inference.outputs`. Every input (each frame of a
folder too) is checked before the model loads; a bad input (file, unit, intrinsics, checkpoint, an --out that
cannot be written) exits with status 2 and writes nothing, except that a folder's frames that fail to read are
reported and skipped, the others run, and the status is then 2. Each frame's files appear together once all are
written, so a run stopped midway keeps the frames it finished; the next run removes what the stopped one staged.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import sys
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

from tqdm import tqdm

# the parser and its checks need the standard library only: --help and a usage error answer at once, and the
# model's libraries (torch, Lightning, matplotlib, ...) load when a run starts
from transdiff.inference.folders import (
    FRAME_FILE,
    OUTPUT_FORMATS,
    UNCERTAINTY_MAX,
    is_stale_staging,
    remove_stale_staging,
    why_not_replaceable,
    why_unwritable,
)
from transdiff.pretrained import SHIPPED_WEIGHTS, WEIGHTS_ENV, default_weights

if TYPE_CHECKING:
    import numpy as np

    from transdiff.inference.frames import RGBDFrame
    from transdiff.pipeline import TransDiffPipeline

PROG = "transdiff-infer"
FLAGS = ("fx", "fy", "cx", "cy")


class UsageError(Exception):
    """An option the input rules out, found once the frames are listed: status 2, as argparse's errors."""


class PendingFrame(NamedTuple):
    """A frame to complete: ``read`` reads and checks it (a single frame was read when listed); ``inputs`` is what
    ``frame.json`` records of where it came from."""

    name: str
    directory: Path
    read: Callable[[], RGBDFrame]
    inputs: dict


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Complete the depth of transparent objects in RGB-D frames with a TransDiff checkpoint.",
        allow_abbrev=False,
    )
    model = parser.add_argument_group("model")
    weights = model.add_mutually_exclusive_group()
    weights.add_argument(
        "--weights", type=Path,
        help=f"a weights folder (transdiff-export); default: ${WEIGHTS_ENV} where set, else the shipped "
        f"{SHIPPED_WEIGHTS}",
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
        "--eta",
        type=float,
        help="DDIM's eta: 0 deterministic chains, 1 DDPM's noise at each step (default: 0)",
    )
    model.add_argument(
        "--image-size", type=int, nargs=2, metavar=("H", "W"),
        help="working resolution (default: the one the weights or checkpoint were trained at)",
    )  # fmt: skip
    model.add_argument(
        "--keep-raw-outside-mask",
        action=argparse.BooleanOptionalAction,
        help="keep the sensor's depth where valid outside the predicted glass mask (ClearGrasp's rule); "
        "default: the weights' recommended setting (weights.json pipeline), off for a checkpoint",
    )
    model.add_argument(
        "--keep-raw-margin-px",
        type=int,
        help="with --keep-raw-outside-mask: px (at the working resolution) the predicted glass mask grows by "
        "before the sensor's depth is kept beyond it (default: the weights' recommended setting, the refiner's "
        "mask dilation for a checkpoint)",
    )
    model.add_argument(
        "--glass-median-px",
        type=int,
        help="a median (odd window, px) of TransDiff's correction of the refined depth over the predicted glass: "
        "removes its speckle and keeps the outline (0: off; default: the weights' recommended setting, off for "
        "a checkpoint)",
    )
    model.add_argument(
        "--uncertainty",
        action=argparse.BooleanOptionalAction,
        help="compute the uncertainty (its files, the panel's fourth image, the grasps' penalty); "
        "--no-uncertainty: 0.05-0.3 s less a frame, the same depth (default: the weights' recommended setting)",
    )
    model.add_argument("--device", default="cpu", help="torch device (default cpu)")
    model.add_argument(
        "--precision",
        help="bf16: bfloat16 autocast, as bf16-mixed training tests (faster where the CPU/GPU has bf16 units); "
        "default: the weights' recommended setting, 32 for a checkpoint",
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
    output.add_argument(
        "--overwrite",
        action="store_true",
        help=f"replace earlier outputs in a non-empty --out: each frame's folder (--out itself for one frame) is "
        f"replaced whole when it holds only an earlier run's outputs ({FRAME_FILE} and the files it lists); a "
        "folder holding anything else is refused before the run, and nothing is deleted",
    )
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
        "--uncertainty-weight", type=float,
        help="grasp score penalty per metre of uncertainty at the contacts (default: the planner's)",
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
    if args.eta is not None and not args.eta >= 0:
        parser.error("--eta must be >= 0 (0: deterministic DDIM, 1: DDPM's noise at each step)")
    import torch

    try:
        device = torch.device(args.device)
    except RuntimeError as error:
        parser.error(f"--device {args.device!r}: {error}")
    if device.type == "cuda" and not torch.cuda.is_available():
        parser.error(f"--device {args.device}: no CUDA device here; use --device cpu")
    if not args.uncertainty_max > 0:
        parser.error("--uncertainty-max must be positive (metres at the top of the colour scale)")
    if args.uncertainty is False and args.uncertainty_weight is not None:
        parser.error(
            "--uncertainty-weight penalises the uncertainty that --no-uncertainty skips: drop one of them"
        )
    if (
        args.uncertainty is False
        and "uncertainty" in formats
        and args.formats != parser.get_default("formats")
    ):
        parser.error("--formats asks for the uncertainty that --no-uncertainty skips: drop one of them")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        parser.error(f"--out {out} exists and is not a folder")
    staging = out if args.folder is not None else out.parent  # where each frame's files are staged
    for folder in (staging, out):
        reason = why_unwritable(folder)
        if reason:
            parser.error(
                f"--out {out}: cannot write the outputs there ({reason}); pass an --out in a folder you can "
                "write to"
            )
    remove_stale_staging(staging)
    if out.is_dir() and not args.overwrite and any(not is_stale_staging(p) for p in out.iterdir()):
        parser.error(f"--out {out} is not empty: pass another folder, or --overwrite to replace its outputs")
    return formats


def load_pipeline(args: argparse.Namespace) -> TransDiffPipeline:
    """The pipeline of ``--checkpoint``, else of ``--weights``, or a :class:`DataFormatError` that says which
    file goes where."""
    from transdiff.io import DataFormatError
    from transdiff.models.checkpoint import CheckpointError
    from transdiff.pipeline import TransDiffPipeline

    hint = (
        "\n  --checkpoint takes the checkpoint of a TransDiff run (transdiff-train experiment=transdiff), "
        "--priors-checkpoint that of its geometry priors (experiment=priors); without them the weights "
        f"folder --weights (default {default_weights()}) is used"
    )
    for flag, path in (("--checkpoint", args.checkpoint), ("--priors-checkpoint", args.priors_checkpoint)):
        if path is not None and not Path(path).is_file():
            raise DataFormatError(f"{flag} {path}: file does not exist{hint}")
    if args.checkpoint is None and args.priors_checkpoint is not None:
        raise DataFormatError(f"--priors-checkpoint goes with --checkpoint{hint}")
    # the flags a user gave; the others are the weights' recommended settings (or a checkpoint's defaults)
    options = {
        "num_inference_steps": args.num_inference_steps,
        "num_samples": args.num_samples,
        "eta": args.eta,
        "keep_raw_outside_mask": args.keep_raw_outside_mask,
        "keep_raw_margin_px": args.keep_raw_margin_px,
        "glass_median_px": args.glass_median_px,
        "precision": args.precision,
        "uncertainty": args.uncertainty,
    }
    try:
        if args.checkpoint is None:
            args.weights = args.weights or default_weights()
            pipeline = TransDiffPipeline.from_pretrained(args.weights, args.device, **options)
        else:
            pipeline = TransDiffPipeline.from_checkpoint(
                args.checkpoint, args.priors_checkpoint, args.device, **options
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
    from transdiff.inference.intrinsics import intrinsics_from_values, read_intrinsics

    if args.intrinsics is not None:
        return read_intrinsics(args.intrinsics)
    return intrinsics_from_values(*(getattr(args, flag) for flag in FLAGS)), None


def _frames(args: argparse.Namespace) -> list[PendingFrame]:
    """The frames to complete; a single frame is read (checked) now."""
    from transdiff.inference.frames import folder_frames, read_folder_frame, read_frame
    from transdiff.io import safe_name

    out = Path(args.out)
    if args.folder is None:
        K, size = intrinsics_from_args(args)
        source = args.intrinsics or "--fx --fy --cx --cy"
        frame = read_frame(
            args.rgb, args.depth, K, size, args.depth_scale, args.nan_as_missing, intrinsics_source=source
        )
        inputs = {
            "rgb": args.rgb,
            "depth": args.depth,
            "depth_scale": args.depth_scale,
            "intrinsics": args.intrinsics,
        }
        return [PendingFrame(frame.name, out, lambda: frame, inputs)]
    return [
        PendingFrame(
            sample_id,
            out / safe_name(sample_id),
            lambda d=dataset, i=index: read_folder_frame(d, i),
            {"folder": args.folder, "sample_id": sample_id},
        )
        for sample_id, dataset, index in folder_frames(args.folder)
    ]


def _read_or_skip(pending: PendingFrame, failed: dict[str, str]) -> RGBDFrame | None:
    """The frame, or None when it fails to read: it is then reported and recorded in ``failed``, so that one bad
    frame of a folder does not stop the others."""
    from transdiff.io import DataFormatError

    try:
        return pending.read()
    except DataFormatError as error:
        reason = str(error).removeprefix(f"{pending.name}: ")
        tqdm.write(f"{PROG}: skipping frame {pending.name}: {reason}", file=sys.stderr)
        failed[pending.name] = reason
        return None


def _written(pending: PendingFrame, files: Future, progress: tqdm) -> Path:
    """The folder of a frame whose files were being written, once they are (a write's error raised here)."""
    count = len(files.result())
    progress.write(f"{PROG}: {pending.name}: {count} files in {pending.directory}")
    return pending.directory


def run(args: argparse.Namespace, formats: list[str]) -> tuple[list[Path], dict[str, str]]:
    """Read and check the input, load the model, complete and write every frame that reads; returns the output
    folders and the frames that failed to read, with why."""
    from transdiff.inference.api import infer_frame
    from transdiff.inference.outputs import write_frame_outputs
    from transdiff.io import DataFormatError

    frames = _frames(args)
    failed: dict[str, str] = {}
    if args.folder is not None:  # every frame is checked before the model loads (and read again in its turn)
        # two at a time: decoding an image or an EXR file releases the GIL
        with ThreadPoolExecutor(max_workers=2) as readers:
            read = readers.map(lambda pending: _read_or_skip(pending, failed) is not None, frames)
            readable = list(tqdm(read, desc=f"{PROG}: checking", unit="frame", total=len(frames)))
        failed = {p.name: failed[p.name] for p in frames if p.name in failed}  # in the folder's order
        frames = [pending for pending, ok in zip(frames, readable, strict=True) if ok]
        if not frames:
            raise DataFormatError(f"--folder {args.folder}: none of its {len(failed)} frames could be read")
    if args.overwrite:
        for pending in frames:
            reason = why_not_replaceable(pending.directory)
            if reason:
                raise UsageError(f"--overwrite: {reason}; move it away, or pass another --out")
    pipeline = load_pipeline(args)
    planner = None
    if args.grasps:
        from transdiff.grasp.planner import PlannerConfig

        planner = PlannerConfig(
            **({} if args.uncertainty_weight is None else {"uncertainty_weight": args.uncertainty_weight})
        )
    settings = {
        "checkpoint": str(args.checkpoint) if args.checkpoint else None,
        "weights": None if args.checkpoint else str(args.weights),
        "image_size": list(args.image_size),
        **dataclasses.asdict(pipeline.settings),
    }
    written = []
    progress = tqdm(frames, desc=PROG, unit="frame", disable=args.folder is None)
    # a frame's files are written in the background while the next frame computes (one write in flight: a
    # failed write stops the run at the next frame, and every frame before it is complete on disk), and the
    # frame after it is read meanwhile: the global optimization's solver keeps one core busy, not two
    with ThreadPoolExecutor(max_workers=1) as writer, ThreadPoolExecutor(max_workers=1) as reader:
        writing: tuple[PendingFrame, Future] | None = None
        reading = reader.submit(_read_or_skip, frames[0], failed)
        for index, pending in enumerate(progress):
            frame = reading.result()
            if index + 1 < len(frames):
                reading = reader.submit(_read_or_skip, frames[index + 1], failed)
            if frame is None:
                continue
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
            if writing is not None:
                written.append(_written(*writing, progress))
            files = writer.submit(
                write_frame_outputs,
                pending.directory,
                frame,
                result,
                formats,
                settings | {"inputs": pending.inputs},
                args.uncertainty_max,
                replace=args.overwrite,
            )
            writing = (pending, files)
        if writing is not None:
            written.append(_written(*writing, progress))
    return written, failed


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (0 done, 2 bad input or usage, or frames of a folder that failed to
    read, 1 failure while running or writing)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    formats = check_arguments(parser, args)
    logging.basicConfig(level=logging.WARNING, format=f"{PROG}: %(levelname)s: %(message)s")
    from transdiff.io import DataFormatError

    try:
        written, failed = run(args, formats)
    except (DataFormatError, UsageError) as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    except (OSError, RuntimeError) as error:
        print(f"{PROG}: failed: {type(error).__name__}: {error}", file=sys.stderr)
        return 1
    summary = f"{PROG}: outputs of {len(written)} frame(s) in {Path(args.out).resolve()}"
    if failed:
        print(f"{summary}; {len(failed)} frame(s) failed to read and were skipped: {', '.join(failed)}")
        return 2
    print(summary)
    return 0


def console_main() -> None:
    """The ``transdiff-infer`` command: :func:`main`, then the process ends without the interpreter's teardown
    of torch's and diffusers' modules (0.7 s of a one-frame run's wall time). By then every output file is
    written and closed, the worker threads have ended, and the streams and logs are flushed here."""
    status = main()
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


if __name__ == "__main__":  # python -m: the plain exit, so that profilers and coverage see the run end
    sys.exit(main())
