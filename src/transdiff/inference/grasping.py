"""Grasps on a user's completed frame: the table the planner assumes, found in the depth, and named grasp fields.

The antipodal planner works in a world frame whose z = 0 plane is the table top (objects are the points above
it, the hand must stay above it) and whose origin is the middle of its workspace. A simulated scene knows that
pose; a user's frame does not, so the table is the dominant plane of the completed depth (RANSAC, then a least
squares fit to its inliers), or the plane the user gives (``a x + b y + c z + d = 0`` in the camera frame,
metres). The world frame puts its origin on that plane under the centre of the table points seen, z up toward
the camera and x along the camera's x axis. Grasps come back in the camera frame.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from transdiff.geometry.camera import backproject_valid
from transdiff.geometry.support import fit_plane
from transdiff.grasp.grasp_format import GRASP_COLUMNS, rotations, translations
from transdiff.io import DataFormatError

if TYPE_CHECKING:  # the planner (and PyBullet's hand model behind it) loads when a frame's grasps are planned
    from transdiff.grasp.planner import PlannerConfig, PlanResult

#: a plane holding less than this share of the valid pixels is not taken for the table
MIN_TABLE_SHARE = 0.1


def _unit_plane(plane: np.ndarray) -> np.ndarray:
    """``(n, d)`` scaled to a unit normal that faces the camera (the camera, at the origin, has n . 0 + d > 0)."""
    plane = np.asarray(plane, dtype=np.float64)
    norm = np.linalg.norm(plane[:3])
    if plane.shape != (4,) or not np.isfinite(plane).all() or norm < 1e-9:
        raise DataFormatError(
            f"table plane must be 4 finite numbers a b c d with (a, b, c) != 0, got {plane}"
        )
    plane = plane / norm
    return plane if plane[3] > 0 else -plane


def fit_table_plane(
    depth: np.ndarray,
    K: np.ndarray,
    threshold: float = 0.01,
    iterations: int = 200,
    samples: int = 5000,
    seed: int = 0,
) -> np.ndarray:
    """The dominant plane ``(a, b, c, d)`` (unit normal toward the camera) of a depth image's points: the
    RANSAC plane through 3 points with the most points within ``threshold`` metres, refit to its inliers."""
    points = backproject_valid(depth, K)
    if len(points) < 3:
        raise DataFormatError("no table plane: the depth holds fewer than 3 valid pixels")
    plane = fit_plane(points, threshold, iterations, samples, seed)
    share = plane.share if plane is not None else 0.0
    if share < MIN_TABLE_SHARE:
        raise DataFormatError(
            f"no table plane: the largest plane holds {share:.0%} of the valid pixels; pass --table-plane a b c d"
        )
    return plane.as_array()


def table_world_from_camera(
    plane: np.ndarray, depth: np.ndarray, K: np.ndarray, threshold: float = 0.01
) -> np.ndarray:
    """``world_from_camera`` (4, 4) of the planner's world for a table ``plane`` in the camera frame: z along its
    normal, origin on it under the centre of the points within ``threshold`` metres of it."""
    plane = _unit_plane(plane)
    normal, offset = plane[:3], plane[3]
    points = backproject_valid(depth, K)
    near = np.abs(points @ normal + offset) < threshold
    centre = (points[near] if near.any() else points).mean(axis=0)
    origin = centre - (centre @ normal + offset) * normal
    x = np.array([1.0, 0.0, 0.0]) - normal[0] * normal
    if np.linalg.norm(x) < 1e-6:  # the table seen edge-on along the camera's x axis
        x = np.array([0.0, 1.0, 0.0]) - normal[1] * normal
    x /= np.linalg.norm(x)
    camera_from_world = np.eye(4)
    camera_from_world[:3, :3] = np.column_stack([x, np.cross(normal, x), normal])
    camera_from_world[:3, 3] = origin
    return np.linalg.inv(camera_from_world)


def plan_frame_grasps(
    depth: np.ndarray,
    K: np.ndarray,
    uncertainty: np.ndarray | None = None,
    table_plane: np.ndarray | None = None,
    config: PlannerConfig | None = None,
) -> tuple[PlanResult, np.ndarray]:
    """Antipodal grasps (camera frame) on a completed depth image, and the ``world_from_camera`` they assumed."""
    from transdiff.grasp.planner import plan_grasps

    plane = fit_table_plane(depth, K) if table_plane is None else table_plane
    world_from_camera = table_world_from_camera(plane, depth, K)
    return plan_grasps(depth, K, world_from_camera, config, uncertainty), world_from_camera


def grasp_records(grasps: np.ndarray) -> list[dict]:
    """GraspNet rows (N, 17) as dicts with named fields: score, width, height, depth (m), rotation (3x3, columns
    approach, closing, thickness), translation (m) and object_id."""
    scalars = GRASP_COLUMNS[:4]
    return [
        {name: float(row[i]) for i, name in enumerate(scalars)}
        | {"rotation": rotation.tolist(), "translation": translation.tolist(), "object_id": int(row[16])}
        for row, rotation, translation in zip(grasps, rotations(grasps), translations(grasps), strict=True)
    ]
