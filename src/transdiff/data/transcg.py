"""TransCG (Fang et al., 2022) in its published layout: metadata-driven splits, D435 and L515 views."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from transdiff.data.dataset import Frame, FrameDataset
from transdiff.data.sample import DEFAULT_IMAGE_SIZE, DepthSample, build_sample
from transdiff.io import DataFormatError, read_intrinsics_npy, read_png, read_rgb

#: camera index in TransCG's file names -> (name, metres per depth unit)
CAMERAS = {1: ("D435", 1.0 / 1000.0), 2: ("L515", 1.0 / 4000.0)}


class TransCG(FrameDataset):
    """Each scene lists its valid perspectives per camera; the top-level metadata lists the train and test scenes.

    TransCG has no validation split: ``val`` reads the test scenes, as TransCG's own training code does.
    Ground truth below ``min_gt_depth`` (TransCG's evaluation keeps gt >= 0.01 m) is marked missing.
    """

    name = "TransCG"

    def __init__(
        self, root, split, image_size=DEFAULT_IMAGE_SIZE, cameras=("D435", "L515"), min_gt_depth: float = 0.01
    ):
        unknown = set(cameras) - {name for name, _ in CAMERAS.values()}
        if unknown:
            raise ValueError(f"unknown TransCG cameras {sorted(unknown)}; choose from D435, L515")
        self.cameras = tuple(cameras)
        self.min_gt_depth = min_gt_depth
        super().__init__(self.data_root(root), split, image_size)

    @staticmethod
    def data_root(root: str | Path) -> Path:
        """The folder holding ``metadata.json``: ``root`` itself, or its ``data/`` as the download unpacks."""
        root = Path(root).expanduser()
        return root / "data" if (root / "data" / "metadata.json").is_file() else root

    def layout_hint(self) -> str:
        return (
            "expected metadata.json with train/test scene lists, sceneK/metadata.json with "
            "D435_valid_perspective_list and L515_valid_perspective_list, sceneK/<pid>/rgb1.png, depth1.png, "
            "depth1-gt.png, depth1-gt-mask.png (2 for the L515), camera_intrinsics/1-camIntrinsics-D435.npy, "
            "2-camIntrinsics-L515.npy"
        )

    def _json(self, path: Path) -> dict:
        if not path.is_file():
            raise DataFormatError(f"{path}: missing TransCG metadata ({self.layout_hint()})")
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError as error:
            raise DataFormatError(f"{path}: not valid JSON ({error})") from error

    def list_frames(self) -> list[Frame]:
        metadata = self._json(self.root / "metadata.json")
        scene_split = "test" if self.split == "val" else self.split
        if scene_split not in metadata:
            raise DataFormatError(f"{self.root / 'metadata.json'}: has no '{scene_split}' scene list")
        frames = []
        for scene in metadata[scene_split]:
            scene_dir = self.root / f"scene{scene}"
            scene_meta = self._json(scene_dir / "metadata.json")
            for camera, (name, scale) in CAMERAS.items():
                if name not in self.cameras:
                    continue
                key = f"{name}_valid_perspective_list"
                if key not in scene_meta:
                    raise DataFormatError(f"{scene_dir / 'metadata.json'}: has no '{key}'")
                for perspective in scene_meta[key]:
                    view = scene_dir / str(perspective)
                    frames.append(
                        Frame(
                            sample_id=f"scene{scene}/{perspective}/{name}",
                            subset=name,
                            files={
                                "rgb": view / f"rgb{camera}.png",
                                "raw_depth": view / f"depth{camera}.png",
                                "gt_depth": view / f"depth{camera}-gt.png",
                                "mask": view / f"depth{camera}-gt-mask.png",
                                "camera": self.root
                                / "camera_intrinsics"
                                / f"{camera}-camIntrinsics-{name}.npy",
                            },
                            extra={"depth_scale": scale},
                        )
                    )
        return frames

    def read_rgbd(self, frame: Frame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        files, scale = frame.files, frame.extra["depth_scale"]
        raw = read_png(files["raw_depth"], np.uint16).astype(np.float32) * scale
        return read_rgb(files["rgb"]), raw, read_intrinsics_npy(files["camera"])

    def read_frame(self, frame: Frame) -> DepthSample:
        files, scale = frame.files, frame.extra["depth_scale"]
        rgb, raw, K = self.read_rgbd(frame)
        gt = read_png(files["gt_depth"], np.uint16).astype(np.float32) * scale
        gt[gt < self.min_gt_depth] = 0.0
        return build_sample(
            rgb=rgb,
            raw_depth=raw,
            gt_depth=gt,
            mask=read_png(files["mask"]) > 0,
            K=K,
            sample_id=frame.sample_id,
            subset=frame.subset,
            source=str(files["rgb"].parent),
        )
