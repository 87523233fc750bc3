"""Camera intrinsics for a user's frame: read K from the files cameras and datasets ship, check it against the frame.

Formats: ClearGrasp's ``camera_intrinsics.yaml`` (fx, fy, cx, cy, xres, yres), TransCG's 3x3 ``.npy``, a JSON file
(``{"fx", "fy", "cx", "cy"}`` or ``{"K": 3x3}``, either with optional ``"width"``, ``"height"``), or four numbers.
Sizes are (H, W) here, as everywhere in the platform (ClearGrasp's YAML stores width first).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import yaml

from transdiff.geometry.camera import scale_intrinsics
from transdiff.io import (
    DataFormatError,
    read_intrinsics_npy,
    read_intrinsics_yaml,
    require_file,
    write_atomic,
)

log = logging.getLogger(__name__)

INTRINSICS_SUFFIXES = (".yaml", ".yml", ".npy", ".json")


def intrinsics_from_values(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


def read_intrinsics_json(path: str | Path) -> tuple[np.ndarray, tuple[int, int] | None]:
    """K and the (H, W) it refers to (None when the file gives no width and height)."""
    path = require_file(Path(path))
    try:
        fields = json.loads(path.read_text())
        K = (
            np.asarray(fields["K"], dtype=np.float64)
            if "K" in fields
            else intrinsics_from_values(*(float(fields[k]) for k in ("fx", "fy", "cx", "cy")))
        )
        size = (int(fields["height"]), int(fields["width"])) if "width" in fields else None
    except OSError as error:
        raise DataFormatError(f"{path}: cannot read the intrinsics file ({error})") from error
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
        raise DataFormatError(
            f'{path}: expected JSON {{"fx", "fy", "cx", "cy"}} or {{"K": [[...], [...], [...]]}}, optionally '
            f'with "width" and "height" ({error!r})'
        ) from error
    if K.shape != (3, 3):
        raise DataFormatError(f"{path}: intrinsics K must be a 3x3 matrix, got shape {K.shape}")
    return K, size


def read_intrinsics(path: str | Path) -> tuple[np.ndarray, tuple[int, int] | None]:
    """K (3, 3) from a ``.yaml``/``.yml``, ``.npy`` or ``.json`` file, and the (H, W) it refers to if it says."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        K, (width, height) = read_intrinsics_yaml(path)
        return K, (height, width)
    if suffix == ".npy":
        return read_intrinsics_npy(path), None
    if suffix == ".json":
        return read_intrinsics_json(path)
    raise DataFormatError(
        f"{path}: unknown intrinsics format {suffix!r}; pass one of {', '.join(INTRINSICS_SUFFIXES)}"
    )


def write_intrinsics(path: str | Path, K: np.ndarray, image_size: tuple[int, int] | None = None) -> Path:
    """Write K in the format the suffix names (the inverse of :func:`read_intrinsics`); YAML needs the size."""
    path = Path(path)
    suffix = path.suffix.lower()
    K = np.asarray(K, dtype=np.float64)
    if suffix == ".npy":
        return write_atomic(path, lambda tmp: np.save(tmp, K))
    if suffix not in (".yaml", ".yml", ".json"):
        raise ValueError(f"{path}: unknown intrinsics format {suffix!r}; use one of {INTRINSICS_SUFFIXES}")
    if K[0, 1] != 0:
        raise ValueError(f"{path}: {suffix} intrinsics hold no skew; write K with skew as .npy")
    fields = {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2])}
    if suffix == ".json":
        sizes = {"width": image_size[1], "height": image_size[0]} if image_size else {}
        return write_atomic(path, lambda tmp: tmp.write_text(json.dumps(fields | sizes, indent=2) + "\n"))
    if image_size is None:
        raise ValueError(f"{path}: ClearGrasp's YAML intrinsics need the image size (xres, yres)")
    fields |= {"xres": int(image_size[1]), "yres": int(image_size[0])}
    return write_atomic(path, lambda tmp: tmp.write_text(yaml.safe_dump(fields, sort_keys=False)))


def _integer_ratio(from_size: tuple[int, int], to_size: tuple[int, int]) -> bool:
    """Whether ``to_size`` is ``from_size`` shrunk or enlarged by one integer factor on both axes."""
    (h0, w0), (h1, w1) = from_size, to_size
    if h0 * w1 != h1 * w0:
        return False
    return (h0 % h1 == 0 and w0 % w1 == 0) or (h1 % h0 == 0 and w1 % w0 == 0)


def check_intrinsics(
    K: np.ndarray,
    frame_size: tuple[int, int],
    intrinsics_size: tuple[int, int] | None = None,
    source: str = "intrinsics",
) -> np.ndarray:
    """K for a frame of ``frame_size`` (H, W). Intrinsics given for another size are scaled when the frame is an
    integer-ratio resize of it (a camera's half-resolution stream), with a warning, and refused otherwise; then
    the focal lengths must be positive and the principal point inside the image."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise DataFormatError(
            f"{source}: K must be a finite 3x3 matrix with last row [0, 0, 1], got {K.tolist()}"
        )
    (h, w) = frame_size
    if intrinsics_size is not None and tuple(intrinsics_size) != (h, w):
        (h0, w0) = intrinsics_size
        if not _integer_ratio((h0, w0), (h, w)):
            raise DataFormatError(
                f"{source}: intrinsics are for {w0}x{h0} images but the frame is {w}x{h}, which is not an "
                "integer-ratio resize of it; pass the intrinsics of the camera mode that took this frame"
            )
        log.warning("%s: intrinsics are for %dx%d images, scaled to the %dx%d frame", source, w0, h0, w, h)
        K = scale_intrinsics(K, (h0, w0), (h, w))
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DataFormatError(f"{source}: focal lengths must be positive, got fx={K[0, 0]:g}, fy={K[1, 1]:g}")
    cx, cy = K[0, 2], K[1, 2]
    if not (0 <= cx < w and 0 <= cy < h):
        unsized = "" if intrinsics_size else ", the size they are taken to be for (they give none)"
        raise DataFormatError(
            f"{source}: principal point (cx, cy) = ({cx:g}, {cy:g}) lies outside the {w}x{h} frame{unsized}; "
            "are these the intrinsics of another resolution, or cx and cy swapped?"
        )
    return K
