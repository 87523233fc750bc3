"""ClearGrasp (Sajjan et al., 2020) in its published layout: real sets and per-object synthetic sets."""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np

from transdiff.data.dataset import Frame, FrameDataset
from transdiff.data.sample import DEFAULT_IMAGE_SIZE, DepthSample, build_sample
from transdiff.geometry.camera import intrinsics_from_fov, scale_intrinsics
from transdiff.io import (
    DataFormatError,
    read_exr,
    read_exr_depth,
    read_intrinsics_yaml,
    read_png,
    read_rgb,
)

log = logging.getLogger(__name__)

REAL_SUFFIXES = {
    "rgb": "-transparent-rgb-img.jpg",
    "raw_depth": "-transparent-depth-img.exr",
    "gt_depth": "-opaque-depth-img.exr",
    "mask": "-mask.png",
    "normals": "-normals.exr",
}
SYNTHETIC_FILES = {
    "rgb": ("rgb-imgs", "-rgb.jpg"),
    "gt_depth": ("depth-imgs-rectified", "-depth-rectified.exr"),
    "normals": ("camera-normals", "-cameraNormals.exr"),
    "boundaries": ("outlines", "-outlineSegmentation.png"),
    "mask": ("segmentation-masks", "-segmentation-mask.png"),
    "camera": ("json-files", "-masks.json"),
}


def opengl_to_opencv_normals(normals: np.ndarray) -> np.ndarray:
    """ClearGrasp stores normals with y up and z toward the camera; the platform uses y down, z forward.

    Pixels without a normal hold a non-unit marker in ClearGrasp's files (length sqrt(3) in the real sets): they
    become 0, the platform's "unknown"."""
    unit = np.abs(np.linalg.norm(normals, axis=-1, keepdims=True) - 1.0) < 0.05
    return np.where(unit, normals * np.array([1.0, -1.0, -1.0], dtype=np.float32), 0.0).astype(np.float32)


def subset_split(subset: str) -> str | None:
    """The split a ClearGrasp folder belongs to: real sets by their parent (real-val, real-test), synthetic sets
    by their suffix (<object>-train, -val, -test)."""
    parts = Path(subset).parts
    for part in reversed(parts):
        for split in ("train", "val", "test"):
            if part.endswith(f"-{split}"):
                return split
    return None


class ClearGrasp(FrameDataset):
    """Real frames: raw depth from the sensor, ground truth from the same view with opaque twins of the objects.
    Synthetic frames have no sensor depth: as in ClearGrasp, the input is the ground truth with the glass deleted.

    ``subsets``: optional fnmatch patterns on the subset path (e.g. ``["real-test/*"]``) to restrict the set.
    When the root holds no test set, the test split falls back to its validation sets, with a warning.
    """

    name = "ClearGrasp"

    def __init__(self, root, split, image_size=DEFAULT_IMAGE_SIZE, subsets: list[str] | None = None):
        self.subset_patterns = list(subsets) if subsets else None
        super().__init__(root, split, image_size)

    def layout_hint(self) -> str:
        return (
            "expected real folders holding camera_intrinsics.yaml and N-transparent-rgb-img.jpg, "
            "N-transparent-depth-img.exr, N-opaque-depth-img.exr, N-mask.png, or synthetic folders <object>-<split> "
            "holding rgb-imgs/, depth-imgs-rectified/, camera-normals/, outlines/, segmentation-masks/, json-files/"
        )

    def _discover(self) -> dict[str, tuple[str, Path]]:
        """Every ClearGrasp folder under the root: subset path -> (kind, directory)."""
        found: dict[str, tuple[str, Path]] = {}
        for directory, subdirs, files in os.walk(self.root, followlinks=True):
            path = Path(directory)
            subset = path.relative_to(self.root).as_posix() if path != self.root else path.name
            if "camera_intrinsics.yaml" in files and any(f.endswith(REAL_SUFFIXES["rgb"]) for f in files):
                found[subset] = ("real", path)
            elif {"rgb-imgs", "depth-imgs-rectified"} <= set(subdirs):
                found[subset] = ("synthetic", path)
                subdirs.clear()
        if self.subset_patterns:
            from fnmatch import fnmatch

            found = {s: v for s, v in found.items() if any(fnmatch(s, p) for p in self.subset_patterns)}
        return found

    def list_frames(self) -> list[Frame]:
        folders = self._discover()
        chosen = {s: v for s, v in folders.items() if subset_split(s) == self.split}
        if not chosen and self.split == "test":
            chosen = {s: v for s, v in folders.items() if subset_split(s) == "val"}
            if chosen:
                log.warning(
                    "%s holds no ClearGrasp test set; testing on its validation sets %s",
                    self.root,
                    sorted(chosen),
                )
        return self.frames_of(chosen)

    @classmethod
    def frames_of(cls, folders: dict[str, tuple[str, Path]]) -> list[Frame]:
        """The frames of ``{subset: (kind, directory)}`` folders (what ``_discover`` finds), in subset order."""
        frames = []
        for subset, (kind, directory) in sorted(folders.items()):
            found = cls._real_frames if kind == "real" else cls._synthetic_frames
            frames.extend(found(subset, directory))
        return frames

    @staticmethod
    def _real_frames(subset: str, directory: Path) -> list[Frame]:
        ids = sorted(p.name[: -len(REAL_SUFFIXES["rgb"])] for p in directory.glob(f"*{REAL_SUFFIXES['rgb']}"))
        return [
            Frame(
                sample_id=f"{subset}/{i}",
                subset=subset,
                files={role: directory / f"{i}{suffix}" for role, suffix in REAL_SUFFIXES.items()}
                | {"camera": directory / "camera_intrinsics.yaml"},
                extra={"kind": "real"},
            )
            for i in ids
        ]

    @staticmethod
    def _synthetic_frames(subset: str, directory: Path) -> list[Frame]:
        folder, suffix = SYNTHETIC_FILES["rgb"]
        ids = sorted(p.name[: -len(suffix)] for p in (directory / folder).glob(f"*{suffix}"))
        return [
            Frame(
                sample_id=f"{subset}/{i}",
                subset=subset,
                files={role: directory / sub / f"{i}{sfx}" for role, (sub, sfx) in SYNTHETIC_FILES.items()},
                extra={"kind": "synthetic"},
            )
            for i in ids
        ]

    def read_frame(self, frame: Frame) -> DepthSample:
        return self._read_real(frame) if frame.extra["kind"] == "real" else self._read_synthetic(frame)

    def read_rgbd(self, frame: Frame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if frame.extra["kind"] != "real":
            sample = self._read_synthetic(frame)  # its raw depth is made from the ground truth
            return sample["rgb"].permute(1, 2, 0).numpy(), sample["raw_depth"][0].numpy(), sample["K"].numpy()
        files = frame.files
        rgb = read_rgb(files["rgb"])
        K, (width, height) = read_intrinsics_yaml(files["camera"])
        if (rgb.shape[0], rgb.shape[1]) != (height, width):
            K = scale_intrinsics(K, (height, width), rgb.shape[:2])
        return rgb, read_exr_depth(files["raw_depth"]), K

    def _read_real(self, frame: Frame) -> DepthSample:
        files = frame.files
        rgb, raw_depth, K = self.read_rgbd(frame)
        normals = files["normals"]
        return build_sample(
            rgb=rgb,
            raw_depth=raw_depth,
            gt_depth=read_exr_depth(files["gt_depth"]),
            mask=read_png(files["mask"]) > 0,
            normals=opengl_to_opencv_normals(read_exr(normals)[..., :3]) if normals.exists() else None,
            K=K,
            sample_id=frame.sample_id,
            subset=frame.subset,
            source=str(files["rgb"].parent / frame.sample_id.rsplit("/", 1)[-1]) + "-*",
        )

    @staticmethod
    def _read_synthetic(frame: Frame) -> DepthSample:
        files = frame.files
        rgb = read_rgb(files["rgb"])
        gt_depth = read_exr_depth(files["gt_depth"])
        mask = read_png(files["mask"]) > 0
        try:
            fov = json.loads(files["camera"].read_text())["camera"]["field_of_view"]
            K = intrinsics_from_fov(rgb.shape[1], rgb.shape[0], fov["x_axis_rads"], fov["y_axis_rads"])
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as error:
            raise DataFormatError(
                f"{files['camera']}: expected ClearGrasp JSON with camera.field_of_view.x_axis_rads/y_axis_rads ({error!r})"
            ) from error
        return build_sample(
            rgb=rgb,
            raw_depth=np.where(mask, 0.0, gt_depth).astype(np.float32),
            gt_depth=gt_depth,
            mask=mask,
            boundaries=read_png(files["boundaries"]).astype(np.int64),
            normals=opengl_to_opencv_normals(read_exr(files["normals"])[..., :3]),
            K=K,
            sample_id=frame.sample_id,
            subset=frame.subset,
            source=str(files["rgb"]),
        )
