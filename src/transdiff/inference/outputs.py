"""The files of one completed frame, written all or nothing.

Per frame: ``depth.png`` (uint16 millimetres, 0 = missing), ``depth.exr`` and ``depth.npy`` (float32 metres; with an
uncertainty also ``uncertainty.exr``/``.npy``), ``cloud.ply`` (the completed depth's valid pixels in the
camera frame, metres, coloured by the RGB image), ``uncertainty.png`` (magma over a fixed range, written into the
PNG's Description and ``frame.json``), ``panel.png`` (RGB | raw depth | completed depth | uncertainty, the depths
on one colour scale), ``grasps.json`` when grasps were planned, and ``frame.json`` (what was run, K, the files).

The files are written all or nothing (:func:`transdiff.inference.folders.staged_directory`).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np

from transdiff.geometry.camera import backproject_valid
from transdiff.grasp.grasp_format import GRASP_COLUMNS
from transdiff.inference.api import FrameResult
from transdiff.inference.folders import (
    CAMERA_FRAME,
    FRAME_FILE,
    OUTPUT_FORMATS,
    UNCERTAINTY_MAX,
    staged_directory,
)
from transdiff.inference.frames import RGBDFrame
from transdiff.inference.grasping import grasp_records
from transdiff.io import write_atomic, write_exr, write_image, write_png_rgb
from transdiff.pictures import colour_map, panel_image


def write_depth_png(path: str | Path, depth: np.ndarray) -> Path:
    """uint16 millimetres (0 = missing), what depth cameras write; depth beyond 65.535 m, and NaN, are written as
    missing rather than saturated."""
    millimetres = np.round(np.nan_to_num(depth, nan=0.0, posinf=0.0) * 1000.0)
    return write_image(
        path, np.where(millimetres <= 65535, np.clip(millimetres, 0, None), 0).astype(np.uint16)
    )


def colored_points(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points (N, 3) of the valid depth pixels and their uint8 colours (N, 3), row-major order."""
    valid = np.isfinite(depth) & (depth > 0)
    points = backproject_valid(depth, K, valid)
    colours = np.clip(np.round(np.asarray(rgb)[valid] * 255.0), 0, 255).astype(np.uint8)
    return points.astype(np.float32), colours


def write_ply(path: str | Path, points: np.ndarray, colours: np.ndarray) -> Path:
    """A binary little-endian PLY point cloud: float x y z, uchar red green blue (what trimesh, Open3D,
    MeshLab and CloudCompare read)."""
    vertices = np.empty(
        len(points),
        dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")],
    )
    for i, axis in enumerate("xyz"):
        vertices[axis] = points[:, i]
    for i, channel in enumerate(("red", "green", "blue")):
        vertices[channel] = colours[:, i]
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"comment TransDiff point cloud, {CAMERA_FRAME}\n"
        f"element vertex {len(points)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    return write_atomic(path, lambda tmp: tmp.write_bytes(header.encode("ascii") + vertices.tobytes()))


def uncertainty_description(maximum: float) -> str:
    return f"TransDiff uncertainty (the samples' spread and the refined depth's own), magma colour map, 0 to {maximum:g} m"


def write_uncertainty_png(
    path: str | Path, uncertainty: np.ndarray, maximum: float = UNCERTAINTY_MAX
) -> Path:
    """The uncertainty as a colour image on the fixed scale 0 .. ``maximum`` metres (stated in its metadata)."""
    shown = colour_map(uncertainty, 0.0, maximum, cv2.COLORMAP_MAGMA)
    return write_png_rgb(path, shown, uncertainty_description(maximum))


def grasps_document(grasps: np.ndarray, world_from_camera: np.ndarray) -> dict:
    return {
        "frame": CAMERA_FRAME,
        "format": "GraspNet 17 columns: " + ", ".join(GRASP_COLUMNS),
        "table_world_from_camera": np.asarray(world_from_camera).tolist(),
        "rows": np.asarray(grasps).tolist(),
        "grasps": grasp_records(grasps),
    }


def _write_json(path: Path, payload: dict) -> Path:
    return write_atomic(path, lambda tmp: tmp.write_text(json.dumps(payload, indent=2) + "\n"))


def write_frame_outputs(
    directory: str | Path,
    frame: RGBDFrame,
    result: FrameResult,
    formats: Iterable[str] = OUTPUT_FORMATS,
    info: dict | None = None,
    uncertainty_max: float = UNCERTAINTY_MAX,
    replace: bool = False,
) -> list[Path]:
    """Write a frame's outputs (``formats`` of :data:`OUTPUT_FORMATS`, grasps when planned, ``frame.json``) into
    ``directory``, all or nothing; ``info`` (settings, input files) goes into ``frame.json``; ``replace``: an
    earlier output there is replaced whole (see :func:`staged_directory`). Returns the files."""
    formats = set(formats)
    unknown = formats - set(OUTPUT_FORMATS)
    if unknown:
        raise ValueError(f"unknown output formats {sorted(unknown)}; choose from {', '.join(OUTPUT_FORMATS)}")
    directory = Path(directory)
    uncertainty = result.uncertainty
    with staged_directory(directory, replace) as stage:
        names: dict[str, Path] = {}
        if "png" in formats:
            names["depth_png"] = write_depth_png(stage / "depth.png", result.depth)
        for array_format, write in (
            ("exr", lambda p, a: write_exr(p, a, half=False)),
            ("npy", lambda p, a: write_atomic(p, lambda tmp: np.save(tmp, a.astype(np.float32)))),
        ):
            if array_format in formats:
                names[f"depth_{array_format}"] = write(stage / f"depth.{array_format}", result.depth)
                if uncertainty is not None:
                    names[f"uncertainty_{array_format}"] = write(
                        stage / f"uncertainty.{array_format}", uncertainty
                    )
        points = None
        if "ply" in formats:
            cloud, colours = colored_points(frame.rgb, result.depth, result.K)
            points = len(cloud)
            names["cloud"] = write_ply(stage / "cloud.ply", cloud, colours)
        if "uncertainty" in formats and uncertainty is not None:
            names["uncertainty_png"] = write_uncertainty_png(
                stage / "uncertainty.png", uncertainty, uncertainty_max
            )
        if "panel" in formats:
            panel = panel_image(
                frame.rgb, frame.depth, result.depth, uncertainty, uncertainty_max, frame.name
            )
            names["panel"] = write_png_rgb(stage / "panel.png", panel)
        if result.grasps is not None:
            names["grasps"] = _write_json(
                stage / "grasps.json", grasps_document(result.grasps, result.world_from_camera)
            )
        summary = {
            "name": frame.name,
            "size": list(result.depth.shape),
            "K": result.K.tolist(),
            "frame": CAMERA_FRAME,
            "depth_png_unit": "millimetres (uint16, 0 = missing)",
            "uncertainty_png": uncertainty_description(uncertainty_max) if uncertainty is not None else None,
            "points": points,
            "grasps": None if result.grasps is None else len(result.grasps),
            "files": {key: path.name for key, path in names.items()},
        } | (info or {})
        _write_json(stage / FRAME_FILE, summary)
        written = [*names.values(), stage / FRAME_FILE]
    return [directory / path.name for path in written]
