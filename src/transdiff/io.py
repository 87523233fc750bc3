"""Readers and writers for the image formats of the public transparent-object datasets.

Every reader raises :class:`DataFormatError` naming the file and saying what was expected, so that a broken
download is reported at the file that is broken instead of as a shape error deep inside a training step.
"""

from __future__ import annotations

import hashlib
import os
import re
import secrets
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
import OpenEXR
import yaml

#: A depth map whose median valid value exceeds this is taken to be in millimetres, not metres.
MILLIMETRE_MEDIAN_THRESHOLD = 20.0


def file_sha256(path: str | Path) -> str:
    """The file's sha256 (hex), read in blocks: what a cache key or a weights index records of a file."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def safe_name(sample_id: str) -> str:
    """A file name for a sample id (ids hold slashes: ``real-test/d435/000000153``)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "__", sample_id)


class DataFormatError(ValueError):
    """A dataset file is missing, unreadable, or holds values of the wrong kind or unit."""


def require_file(path: Path) -> Path:
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(f"{path}: file does not exist")
    if path.stat().st_size == 0:
        raise DataFormatError(f"{path}: file is empty; re-download or regenerate it")
    return path


def read_rgb(path: str | Path) -> np.ndarray:
    """Read a colour image as float32 RGB in [0, 1], shape (H, W, 3)."""
    path = require_file(Path(path))
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DataFormatError(f"{path}: not a readable image (expected an 8-bit JPEG or PNG colour image)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0


def read_png(path: str | Path, dtype: type | None = None, all_channels: bool = False) -> np.ndarray:
    """Read a PNG exactly as stored (uint8 masks/labels, uint16 depth): (H, W), channel 0 of a colour PNG, or
    with ``all_channels`` (H, W, C) for a colour PNG, for callers that must check the channels agree."""
    path = require_file(Path(path))
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise DataFormatError(f"{path}: not a readable PNG")
    if image.ndim == 3 and not all_channels:
        image = image[..., 0]
    if dtype is not None and image.dtype != dtype:
        raise DataFormatError(f"{path}: holds {image.dtype} pixels, expected {np.dtype(dtype).name}")
    return image


def read_exr(path: str | Path) -> np.ndarray:
    """Read an OpenEXR image as float32 (H, W, C), channels in R, G, B(, A) order.

    ClearGrasp stores depth as half-float with R = G = B; callers take channel 0.
    """
    path = require_file(Path(path))
    try:
        with OpenEXR.File(str(path)) as exr:
            channels = exr.channels()
            if len(channels) == 1:
                pixels = next(iter(channels.values())).pixels
            else:
                ordered = [name for name in ("R", "G", "B", "A", "Y", "Z") if name in channels]
                if not ordered:
                    raise DataFormatError(
                        f"{path}: EXR channels {sorted(channels)} hold no R/G/B/Y/Z channel"
                    )
                pixels = np.stack([channels[name].pixels for name in ordered], axis=-1)
    except DataFormatError:
        raise
    except Exception as error:  # OpenEXR raises plain RuntimeError/OSError for corrupt files
        raise DataFormatError(f"{path}: not a readable OpenEXR file ({error})") from error
    pixels = np.asarray(pixels, dtype=np.float32)
    return pixels[..., None] if pixels.ndim == 2 else pixels


def read_exr_depth(path: str | Path) -> np.ndarray:
    """Read a depth EXR (metres) as float32 (H, W); non-finite values become 0 (= missing)."""
    depth = read_exr(path)[..., 0]
    return np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)


def check_depth_metres(depth: np.ndarray, source: str, allow_empty: bool = False) -> np.ndarray:
    """Refuse depth that is all missing or that looks like millimetres; return it unchanged otherwise."""
    valid = depth[np.isfinite(depth) & (depth > 0)]
    if valid.size == 0:
        if allow_empty:
            return depth
        raise DataFormatError(
            f"{source}: depth holds no valid pixel (all zero or NaN); the sample cannot be used"
        )
    median = float(np.median(valid))
    if median > MILLIMETRE_MEDIAN_THRESHOLD:
        raise DataFormatError(
            f"{source}: median depth is {median:.1f}, which looks like millimetres; depth must be in metres "
            "(divide by 1000, or set the reader's depth scale)"
        )
    return depth


def read_intrinsics_yaml(path: str | Path) -> tuple[np.ndarray, tuple[int, int]]:
    """Read ClearGrasp's ``camera_intrinsics.yaml``: returns K (3, 3) and the (width, height) it refers to."""
    path = require_file(Path(path))
    try:
        fields = yaml.safe_load(path.read_text())
        K = np.array(
            [[fields["fx"], 0.0, fields["cx"]], [0.0, fields["fy"], fields["cy"]], [0.0, 0.0, 1.0]],
            dtype=np.float64,
        )
        size = (int(fields["xres"]), int(fields["yres"]))
    except (yaml.YAMLError, KeyError, TypeError) as error:
        raise DataFormatError(
            f"{path}: expected a YAML mapping with fx, fy, cx, cy, xres, yres ({error!r})"
        ) from error
    return K, size


def read_intrinsics_npy(path: str | Path) -> np.ndarray:
    """Read a TransCG ``*-camIntrinsics-*.npy`` 3x3 matrix."""
    path = require_file(Path(path))
    try:
        K = np.load(path).astype(np.float64)
    except (ValueError, OSError) as error:
        raise DataFormatError(f"{path}: not a readable .npy array ({error})") from error
    if K.shape != (3, 3):
        raise DataFormatError(f"{path}: intrinsics must be a 3x3 matrix, got shape {K.shape}")
    return K


@contextmanager
def atomic_path(final: str | Path):
    """Yield a temporary path beside ``final`` and rename it into place only if the block succeeds.

    Readers of a run directory never see a half-written file: it is either complete or absent.
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    # not mkstemp, whose files are 0600 whatever the umask: the file gets the permissions any new file would
    temporary = final.parent / f".{final.name}.{secrets.token_hex(6)}{final.suffix}"
    os.close(os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    try:
        yield Path(temporary)
        os.replace(temporary, final)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)


def write_atomic(final: str | Path, write: Callable[[Path], None]) -> Path:
    """Write a file through ``write(tmp_path)`` and rename it into place."""
    with atomic_path(final) as temporary:
        write(temporary)
    return Path(final)


def write_exr(path: str | Path, image: np.ndarray, half: bool = True) -> Path:
    """Write (H, W) or (H, W, 3) float data as an RGB OpenEXR file (a 2-D image is replicated to R = G = B, as
    ClearGrasp stores depth), atomically."""
    pixels = np.asarray(image, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = np.repeat(pixels[..., None], 3, axis=-1)
    pixels = np.ascontiguousarray(pixels.astype(np.float16 if half else np.float32))
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}

    def write(tmp: Path) -> None:
        with OpenEXR.File(header, {"RGB": pixels}) as exr:
            exr.write(str(tmp))

    return write_atomic(path, write)


def write_image(path: str | Path, image: np.ndarray) -> Path:
    """Write an image with OpenCV atomically: float RGB in [0, 1] as 8-bit, integer arrays as stored."""
    path = Path(path)
    if np.issubdtype(image.dtype, np.floating):
        image = cv2.cvtColor((np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8), cv2.COLOR_RGB2BGR)

    def write(tmp: Path) -> None:
        if not cv2.imwrite(str(tmp), image):  # the temporary file keeps the suffix, which picks the format
            raise OSError(f"{path}: OpenCV could not write the image")

    return write_atomic(path, write)


def write_png_rgb(path: str | Path, image: np.ndarray, description: str | None = None) -> Path:
    """A uint8 RGB image as PNG, atomically, with an optional ``Description`` text chunk (what its colours mean;
    Pillow writes it, OpenCV cannot)."""
    from PIL import Image, PngImagePlugin

    info = PngImagePlugin.PngInfo()
    if description:
        info.add_text("Description", description)
    picture = Image.fromarray(np.asarray(image, np.uint8))
    return write_atomic(path, lambda tmp: picture.save(tmp, format="PNG", pnginfo=info, compress_level=1))
