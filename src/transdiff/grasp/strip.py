"""A picture strip of a round's attempts: what the camera saw, the method's depth, its error, and the grasp it
chose."""

from __future__ import annotations

import numpy as np

from transdiff.geometry.camera import project
from transdiff.grasp.grasp_format import FINGER_LENGTH
from transdiff.pictures import colour_depth, depth_range
from transdiff.visualize import plt

#: the error row's colour scale: +-this (m), blue nearer than the truth, red farther
ERROR_RANGE_M = 0.02


def grasp_polyline(grasp: np.ndarray, K: np.ndarray) -> np.ndarray | None:
    """Pixel (u, v) vertices (5, 2) of a camera-frame grasp drawn as the hand's outline: fingertip, finger base,
    across the palm, the other finger's base and tip. None if it is behind the camera."""
    rotation, centre, width, depth = grasp[4:13].reshape(3, 3), grasp[13:16], grasp[1], grasp[3]
    approach, closing = rotation[:, 0], rotation[:, 1]
    tip, base = depth * approach, (depth - FINGER_LENGTH) * approach
    half = width / 2 * closing
    points = np.array([centre - half + tip, centre - half + base, centre + half + base, centre + half + tip])
    points = np.vstack([points[:2], (points[1] + points[2]) / 2 - 0.03 * approach, points[2:]])
    if np.any(points[:, 2] <= 1e-3):
        return None
    return project(points, K)


def attempt_strip(frames: list[dict], title: str = "", max_columns: int = 8):
    """Columns = attempts; rows: the RGB (or the raw depth when the RGB was not rendered), the method's depth, and
    its error against the ground truth (+-``ERROR_RANGE_M``, grey where either is missing), each with the chosen
    grasp (green: success, red: failure)."""
    frames = frames[:max_columns]
    columns = max(len(frames), 1)
    figure, axes = plt.subplots(3, columns, figsize=(3.0 * columns, 7.0), squeeze=False)
    for c, frame in enumerate(frames):
        low, high = depth_range(frame["raw_depth"], frame["depth"])
        top = frame["rgb"] if frame["rgb"] is not None else colour_depth(frame["raw_depth"], low, high)
        axes[0][c].imshow(np.clip(top, 0, 1))
        axes[1][c].imshow(colour_depth(frame["depth"], low, high))
        valid = (frame["depth"] > 0) & (frame["gt_depth"] > 0)
        error = np.ma.masked_where(~valid, frame["depth"] - frame["gt_depth"])
        axes[2][c].set_facecolor("0.6")
        axes[2][c].imshow(error, cmap="RdBu_r", vmin=-ERROR_RANGE_M, vmax=ERROR_RANGE_M)
        ok = frame["label"].startswith("success")
        if frame["grasp"] is not None:
            line = grasp_polyline(frame["grasp"], frame["K"])
            if line is not None:
                for axis in axes[:, c]:
                    axis.plot(line[:, 0], line[:, 1], color="lime" if ok else "red", linewidth=2)
        axes[0][c].set_title(f"attempt {c}: {frame['label']}", fontsize=8)
        height, width = frame["depth"].shape
        for axis in axes[:, c]:
            axis.set_xlim(-0.5, width - 0.5)
            axis.set_ylim(height - 0.5, -0.5)
            axis.set_xticks([])
            axis.set_yticks([])
    axes[0][0].set_ylabel("RGB" if frames and frames[0]["rgb"] is not None else "raw depth", fontsize=8)
    axes[1][0].set_ylabel("method's depth + grasp", fontsize=8)
    axes[2][0].set_ylabel(f"error: blue nearer, red farther\n(+-{100 * ERROR_RANGE_M:g} cm)", fontsize=8)
    if title:
        figure.suptitle(title, fontsize=9)
    figure.tight_layout()
    return figure
