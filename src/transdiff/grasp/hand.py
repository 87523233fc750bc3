"""The Panda hand as the planner sees it: convex hulls of its palm and fingers (from pybullet_data's collision
meshes), swept from the pre-grasp pose to the grasp, and the checks against the cloud and the table."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet_data
import trimesh
from scipy.spatial import ConvexHull, HalfspaceIntersection

from transdiff.grasp.grasp_format import FINGER_JOINT_Z, FINGERTIP_OFFSET, MAX_WIDTH

#: the Franka Panda model of pybullet_data (URDF and meshes)
PANDA_DIR = Path(pybullet_data.getDataPath()) / "franka_panda"
#: half the finger pads' extent (m) along the hand's x: points farther off the fingers' plane are not between them
PAD_HALF_HEIGHT = 0.009
#: the hull plane test runs in this many shares of the planes (each on the points the earlier ones left)
PLANE_SHARES = 4


@dataclass(frozen=True)
class HandGeometry:
    """Convex hulls of the Panda hand in its own frame, swept from the pre-grasp pose to the grasp pose:
    ``(normals (k, 3), offsets (k,))`` with ``normals @ p + offsets <= 0`` inside. A finger's hull is given
    closed (q = 0); at opening q the left one moves by +q along y, the right one by -q."""

    palm: tuple[np.ndarray, np.ndarray]
    left: tuple[np.ndarray, np.ndarray]
    right: tuple[np.ndarray, np.ndarray]
    palm_vertices: np.ndarray
    left_vertices: np.ndarray
    right_vertices: np.ndarray
    palm_front: float  # z of the palm's face toward the fingers
    pad_half_height: float  # half the fingers' extent along the hand's x
    reach: float  # radius around the grasp centre that holds the swept hand
    pregrasp_distance: float  # how far back along the approach the sweep starts (m)


def _swept_hull(vertices: np.ndarray, distance: float):
    swept = np.vstack([vertices, vertices - [0.0, 0.0, distance]])
    hull = ConvexHull(swept)
    return (hull.equations[:, :3], hull.equations[:, 3]), swept[hull.vertices]


@functools.cache
def hand_geometry(pregrasp_distance: float = 0.05) -> HandGeometry:
    def vertices(name: str) -> np.ndarray:
        mesh = trimesh.load(PANDA_DIR / "meshes" / "collision" / f"{name}.obj", force="mesh")
        return np.asarray(mesh.convex_hull.vertices, dtype=np.float64)

    palm = vertices("hand")
    finger = vertices("finger") + [0.0, 0.0, FINGER_JOINT_Z]
    mirrored = finger * [-1.0, -1.0, 1.0]  # the right finger is the left one turned half a turn about z
    palm_planes, palm_swept = _swept_hull(palm, pregrasp_distance)
    left_planes, left_swept = _swept_hull(finger, pregrasp_distance)
    right_planes, right_swept = _swept_hull(mirrored, pregrasp_distance)
    everything = np.vstack(
        [palm_swept, left_swept + [0, MAX_WIDTH / 2, 0], right_swept - [0, MAX_WIDTH / 2, 0]]
    )
    return HandGeometry(
        palm=palm_planes,
        left=left_planes,
        right=right_planes,
        palm_vertices=palm_swept,
        left_vertices=left_swept,
        right_vertices=right_swept,
        palm_front=float(palm[:, 2].max()),
        pad_half_height=PAD_HALF_HEIGHT,
        reach=float(np.linalg.norm(everything - [0, 0, FINGERTIP_OFFSET], axis=1).max()) + 0.01,
        pregrasp_distance=pregrasp_distance,
    )


@functools.cache
def _grown_bounds(pregrasp_distance: float, part: str, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Corners (low, high) of the box around the hull ``part`` grown by ``margin`` along its face normals: no
    point outside that box can pass the hull's plane test, so :func:`_inside` tests only the points in it."""
    hand = hand_geometry(pregrasp_distance)
    normals, offsets = getattr(hand, part)
    interior = getattr(hand, f"{part}_vertices").mean(axis=0)
    corners = HalfspaceIntersection(np.column_stack([normals, offsets - margin]), interior).intersections
    return corners.min(axis=0) - 1e-9, corners.max(axis=0) + 1e-9


def _inside_count(points: np.ndarray, hand: HandGeometry, part: str, shift_y: float, margin: float) -> int:
    """How many points lie within ``margin`` of the hull ``part`` moved by ``shift_y`` along y."""
    low, high = _grown_bounds(hand.pregrasp_distance, part, margin)
    shift = np.array([0.0, shift_y, 0.0])
    points = points[np.all((points >= low + shift) & (points <= high + shift), axis=1)]
    normals, offsets = getattr(hand, part)
    # a hull moved by +shift_y along y: n . (p - s e_y) + b <= 0; a point must pass every plane, so the planes are
    # tested a share at a time on the points that passed the shares before
    limits = margin - (offsets - normals[:, 1] * shift_y)
    for share in np.array_split(np.arange(len(normals)), PLANE_SHARES):
        points = points[np.all(points @ normals[share].T <= limits[share], axis=1)]
    return len(points)


def hand_collides(
    local: np.ndarray, opening: float, hand: HandGeometry, margin: float, tolerated: int = 0
) -> bool:
    """Whether hand-frame points fall in the swept palm or either open finger (each opening/2 off centre)."""
    half = opening / 2
    count = 0
    for part, shift in (("palm", 0.0), ("left", half), ("right", -half)):
        count += _inside_count(local, hand, part, shift, margin)
        if count > tolerated:
            return True
    return False


def hand_below_table(
    rotation: np.ndarray, origin: np.ndarray, opening: float, hand: HandGeometry, margin: float
) -> bool:
    half = opening / 2
    lowest = min(
        float(((vertices + [0.0, shift, 0.0]) @ rotation.T + origin)[:, 2].min())
        for vertices, shift in (
            (hand.palm_vertices, 0.0),
            (hand.left_vertices, half),
            (hand.right_vertices, -half),
        )
    )
    return lowest < margin
