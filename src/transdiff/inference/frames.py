"""A user's RGB-D frames: one RGB image with its depth file, or a folder in ClearGrasp's or TransCG's layout.

Every check fails with a :class:`~transdiff.io.DataFormatError` that says what to pass instead: unit mistakes
(millimetres read as metres, metres divided by 1000) are the commonest way to get a plausible-looking but wrong
completion, so they are refused rather than guessed.

NaN and inf in a depth file are refused by default: some tools mark holes with NaN, others write NaN where the
conversion itself broke, and the two look the same. ``nan_as_missing`` treats them as holes (0), with a warning.
Folders in a dataset's layout follow that dataset's convention instead: ClearGrasp's EXRs mark holes with NaN,
and its reader turns them into 0.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from transdiff.data.cleargrasp import ClearGrasp
from transdiff.data.dataset import FrameDataset
from transdiff.data.transcg import TransCG
from transdiff.inference.intrinsics import check_intrinsics
from transdiff.io import MILLIMETRE_MEDIAN_THRESHOLD, DataFormatError, read_exr, read_png, read_rgb

log = logging.getLogger(__name__)

#: a median valid depth below this (m) is nearer than depth sensors see: metres divided once more by the scale
NEAR_MEDIAN_THRESHOLD = 0.05
DEPTH_SUFFIXES = (".png", ".exr", ".npy")


@dataclass(frozen=True)
class RGBDFrame:
    """One frame to complete: ``rgb`` (H, W, 3) float32 in [0, 1], ``depth`` (H, W) float32 metres (0 = missing),
    ``K`` (3, 3) of this image size; ``name`` names its outputs."""

    name: str
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray


def read_depth(
    path: str | Path, depth_scale: float | None = None, nan_as_missing: bool = False
) -> np.ndarray:
    """Depth in metres from a 16-bit PNG (``depth_scale`` metres per unit, required: PNGs store mm, 1/4000 m...;
    one channel, or channels that agree), an EXR or a NPY file (metres unless ``depth_scale`` says otherwise)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if depth_scale is not None and not depth_scale > 0:
        raise DataFormatError(f"--depth-scale must be positive (metres per stored unit), got {depth_scale:g}")
    if suffix == ".png":
        stored = read_png(path, all_channels=True)
        if stored.dtype != np.uint16:
            raise DataFormatError(
                f"{path}: an 8-bit PNG cannot hold metric depth (256 levels); pass a 16-bit PNG "
                "with --depth-scale, or an EXR or NPY in metres"
            )
        if stored.ndim == 3:
            if not (stored == stored[..., :1]).all():
                # e.g. depth in one channel and a colour map or an alpha in the others: no channel is a safe guess
                raise DataFormatError(
                    f"{path}: the PNG holds {stored.shape[-1]} channels that differ; pass the depth as a "
                    "single-channel 16-bit PNG (with --depth-scale), or as an EXR or NPY in metres"
                )
            stored = stored[..., 0]
        if depth_scale is None:
            raise DataFormatError(
                f"{path}: a 16-bit PNG depth needs --depth-scale (metres per unit): 0.001 for millimetres "
                "(RealSense D435, TransCG's D435), 0.00025 for TransCG's L515"
            )
    elif suffix == ".exr":
        channels = read_exr(path)
        first = np.broadcast_to(channels[..., :1], channels.shape)
        if not np.array_equal(first, channels, equal_nan=True):
            # e.g. a render's RGBA + Z: which channel holds the depth is a guess this reader will not make
            raise DataFormatError(
                f"{path}: the EXR holds {channels.shape[-1]} different channels; pass a depth EXR with one "
                "channel (or R = G = B, as ClearGrasp's), or the depth as .npy"
            )
        stored = channels[..., 0]
    elif suffix == ".npy":
        try:
            stored = np.load(path)
        except (ValueError, OSError) as error:
            raise DataFormatError(f"{path}: not a readable .npy array ({error})") from error
        stored = np.squeeze(stored)
        if stored.ndim != 2 or not np.issubdtype(stored.dtype, np.number):
            raise DataFormatError(
                f"{path}: depth must be an (H, W) numeric array, got {stored.dtype} {stored.shape}"
            )
    else:
        raise DataFormatError(
            f"{path}: unknown depth format {suffix!r}; pass one of {', '.join(DEPTH_SUFFIXES)}"
        )
    depth = stored.astype(np.float32) * np.float32(1.0 if depth_scale is None else depth_scale)
    bad = ~np.isfinite(depth)
    if bad.any():
        if not nan_as_missing:
            raise DataFormatError(
                f"{path}: depth holds {int(bad.sum())} NaN/inf pixels; mark missing depth with 0, or pass "
                "--nan-as-missing to treat them as missing"
            )
        log.warning("%s: %d NaN/inf depth pixels treated as missing", path, int(bad.sum()))
        depth = np.where(bad, 0.0, depth).astype(np.float32)
    if (depth < 0).any():
        raise DataFormatError(
            f"{path}: depth holds {int((depth < 0).sum())} negative values; 0 marks missing depth"
        )
    return depth


def check_depth(depth: np.ndarray, source: str, depth_scale: float | None = None) -> np.ndarray:
    """Refuse depth with no valid pixel and depth in the wrong unit, saying which ``--depth-scale`` fixes it."""
    valid = depth[depth > 0]
    if valid.size == 0:
        raise DataFormatError(
            f"{source}: depth holds no valid pixel (all 0 = missing); nothing to complete from"
        )
    scale = 1.0 if depth_scale is None else depth_scale
    median = float(np.median(valid))
    if median > MILLIMETRE_MEDIAN_THRESHOLD:
        advice = (
            "which looks like millimetres: pass --depth-scale 0.001"
            if scale == 1.0
            else "farther than depth sensors see: check --depth-scale (0.001 for millimetres, 0.00025 for an L515)"
        )
        raise DataFormatError(
            f"{source}: median depth is {median:.4g} m with depth scale {scale:g}, {advice}"
        )
    if median < NEAR_MEDIAN_THRESHOLD:
        advice = (
            f"the file looks like metres already: pass --depth-scale {scale * 1000:g}"
            if scale < 1.0
            else "check the depth's unit (metres expected) and --depth-scale"
        )
        raise DataFormatError(
            f"{source}: median depth is {median:.4g} m with depth scale {scale:g}, nearer than depth sensors "
            f"see; {advice}"
        )
    return depth


def read_frame(
    rgb: str | Path,
    depth: str | Path,
    K: np.ndarray,
    intrinsics_size: tuple[int, int] | None = None,
    depth_scale: float | None = None,
    nan_as_missing: bool = False,
    name: str | None = None,
    intrinsics_source: str = "intrinsics",
) -> RGBDFrame:
    """Read and check one frame; ``K`` is for ``intrinsics_size`` (H, W) when given (see ``check_intrinsics``),
    and came from ``intrinsics_source`` (a file, flags), which its errors name."""
    image = read_rgb(rgb)
    metres = read_depth(depth, depth_scale, nan_as_missing)
    if image.shape[:2] != metres.shape:
        (h, w), (dh, dw) = image.shape[:2], metres.shape
        raise DataFormatError(
            f"{rgb}: the RGB image is {w}x{h} but the depth {depth} is {dw}x{dh}; pass the depth registered "
            "to the colour camera (RealSense: align depth to color), at the RGB image's size"
        )
    check_depth(metres, str(depth), depth_scale)
    K = check_intrinsics(K, metres.shape, intrinsics_size, intrinsics_source)
    return RGBDFrame(name=name or Path(rgb).stem, rgb=image, depth=metres, K=K)


class _ClearGraspFolder(ClearGrasp):
    """ClearGrasp's reader on every folder in its layout under the root, whatever split the folder's name says
    (a user's capture folder names none)."""

    def list_frames(self):
        return self.frames_of(self._discover())


def folder_datasets(root: str | Path) -> list[FrameDataset]:
    """Readers of a folder: TransCG's layout when it holds TransCG's ``metadata.json`` (every scene of its train
    and test lists), else ClearGrasp's (real or synthetic folders, anywhere below it), at full resolution."""
    root = Path(root).expanduser()
    if not root.is_dir():
        raise DataFormatError(f"{root}: --folder is not a directory")
    metadata = TransCG.data_root(root) / "metadata.json"
    if metadata.is_file():
        try:
            lists = json.loads(metadata.read_text())
        except json.JSONDecodeError as error:
            raise DataFormatError(f"{metadata}: not valid JSON ({error})") from error
        return [TransCG(root, split, image_size=None) for split in ("train", "test") if lists.get(split)]
    try:
        return [_ClearGraspFolder(root, "test", image_size=None)]
    except DataFormatError as error:
        raise DataFormatError(
            f"--folder {root}: holds neither TransCG's metadata.json nor frames in ClearGrasp's layout ({error})"
        ) from error


def folder_frames(root: str | Path) -> list[tuple[str, FrameDataset, int]]:
    """``(sample id, reader, index)`` of every frame of a folder (see :func:`folder_datasets`); read each with
    :func:`read_folder_frame` when it is needed."""
    return [
        (f.sample_id, dataset, i) for dataset in folder_datasets(root) for i, f in enumerate(dataset.frames)
    ]


def read_folder_frame(dataset: FrameDataset, index: int) -> RGBDFrame:
    """One frame of a dataset reader, without its ground truth (a capture in the layout may have none), with the
    checks of a single frame: sizes, units, intrinsics."""
    frame = dataset.frames[index]
    rgb, depth, K = dataset.read_rgbd(frame)
    if rgb.shape[:2] != depth.shape:
        raise DataFormatError(
            f"{frame.sample_id}: the RGB image is {rgb.shape[1]}x{rgb.shape[0]} but its depth is "
            f"{depth.shape[1]}x{depth.shape[0]}"
        )
    check_depth(depth, frame.sample_id)
    K = check_intrinsics(K, depth.shape, source=f"{frame.sample_id} (intrinsics)")
    return RGBDFrame(name=frame.sample_id, rgb=rgb, depth=depth, K=K)
