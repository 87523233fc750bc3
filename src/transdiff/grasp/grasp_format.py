"""GraspNet's grasp format (17 columns) and the pose of the Panda hand that executes a grasp.

A grasp row, as graspnetAPI's ``GraspGroup`` stores it::

    score, width, height, depth, R[0, 0], R[0, 1], ..., R[2, 2], tx, ty, tz, object_id

``R`` (row-major) has the approach direction as its first column (x: the way the hand moves onto the object), the
closing direction as its second (y: from one finger to the other) and ``z = x cross y`` (the fingers' thickness,
``height``). ``t`` is the grasp centre, on the line between the two contacts; the fingertips reach ``depth``
beyond it along the approach, and ``width`` is the opening of the fingers. Rows are in whatever frame ``R`` and
``t`` are given in: GraspNet's are in the camera frame, and so are the planner's.

The hand is the ``panda_hand`` link of ``pybullet_data/franka_panda/panda.urdf``: its z axis points from the
wrist through the fingers, its y axis is the opening direction of ``panda_finger_joint1``, and the fingertips are
``FINGERTIP_OFFSET`` along z from its origin. So the hand frame is ``[-R z, R y, R x]`` and its origin
``t + (depth - FINGERTIP_OFFSET) * approach``.
"""

from __future__ import annotations

import numpy as np

GRASP_COLUMNS: tuple[str, ...] = (
    "score",
    "width",
    "height",
    "depth",
    *(f"r{i}{j}" for i in range(3) for j in range(3)),
    "tx",
    "ty",
    "tz",
    "object_id",
)
NUM_COLUMNS = len(GRASP_COLUMNS)  # 17

#: panda.urdf: the finger joints sit 0.0584 m along the hand's z axis, and a finger reaches 0.0539 m further
FINGER_JOINT_Z = 0.0584
FINGER_LENGTH = 0.0539
FINGERTIP_OFFSET = FINGER_JOINT_Z + FINGER_LENGTH
#: each finger opens 0 .. 0.04 m: the hand opens 0 .. 0.08 m
MAX_WIDTH = 0.08
#: the fingers' extent across the closing plane (the finger mesh spans x = -0.0105 .. 0.0105)
FINGER_HEIGHT = 0.021


def rotation_from_axes(approach: np.ndarray, closing: np.ndarray) -> np.ndarray:
    """The grasp rotation (..., 3, 3) from an approach and a closing direction: the closing direction is made
    orthogonal to the approach (Gram-Schmidt), then ``z = x cross y``."""
    x = np.asarray(approach, dtype=np.float64)
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.asarray(closing, dtype=np.float64)
    y = y - np.sum(y * x, axis=-1, keepdims=True) * x
    norm = np.linalg.norm(y, axis=-1, keepdims=True)
    if np.any(norm < 1e-9):
        raise ValueError("the closing direction must not be parallel to the approach")
    y = y / norm
    return np.stack([x, y, np.cross(x, y)], axis=-1)


def make_grasps(
    score,
    width,
    depth,
    rotation: np.ndarray,
    translation: np.ndarray,
    object_id=-1,
    height=FINGER_HEIGHT,
) -> np.ndarray:
    """(N, 17) float64 rows from per-grasp values (scalars broadcast), ``rotation`` (N, 3, 3), ``translation``
    (N, 3)."""
    rotation = np.asarray(rotation, dtype=np.float64).reshape(-1, 3, 3)
    n = len(rotation)
    rows = np.empty((n, NUM_COLUMNS))
    rows[:, 0] = score
    rows[:, 1] = width
    rows[:, 2] = height
    rows[:, 3] = depth
    rows[:, 4:13] = rotation.reshape(n, 9)
    rows[:, 13:16] = np.asarray(translation, dtype=np.float64).reshape(n, 3)
    rows[:, 16] = object_id
    return rows


def empty_grasps() -> np.ndarray:
    return np.zeros((0, NUM_COLUMNS))


def check_grasps(grasps: np.ndarray) -> np.ndarray:
    """``grasps`` as an (N, 17) float array, or a ValueError saying what is wrong with it."""
    grasps = np.asarray(grasps, dtype=np.float64)
    if grasps.ndim == 1:
        grasps = grasps[None]
    if grasps.ndim != 2 or grasps.shape[1] != NUM_COLUMNS:
        raise ValueError(
            f"grasps must be (N, {NUM_COLUMNS}) rows in GraspNet's format, got shape {grasps.shape}"
        )
    rotation = grasps[:, 4:13].reshape(-1, 3, 3)
    error = np.abs(rotation @ np.swapaxes(rotation, 1, 2) - np.eye(3)).max(initial=0.0)
    if error > 1e-4:
        raise ValueError(f"grasp rotations must be orthonormal (largest deviation {error:.2g})")
    return grasps


def rotations(grasps: np.ndarray) -> np.ndarray:
    return np.asarray(grasps)[:, 4:13].reshape(-1, 3, 3)


def translations(grasps: np.ndarray) -> np.ndarray:
    return np.asarray(grasps)[:, 13:16]


def transform_grasps(grasps: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """The rows expressed in another frame: ``transform`` (4, 4) maps the rows' frame into the new one (e.g.
    ``world_from_camera`` turns camera-frame grasps into world-frame grasps)."""
    grasps = np.array(grasps, dtype=np.float64, copy=True)
    rotation, offset = transform[:3, :3], transform[:3, 3]
    grasps[:, 4:13] = (rotation @ rotations(grasps)).reshape(-1, 9)
    grasps[:, 13:16] = translations(grasps) @ rotation.T + offset
    return grasps


def hand_pose(grasp: np.ndarray) -> np.ndarray:
    """(4, 4) pose of the Panda hand link that executes a grasp row, in the row's frame."""
    row = check_grasps(grasp)[0]
    rotation = row[4:13].reshape(3, 3)
    approach = rotation[:, 0]
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([-rotation[:, 2], rotation[:, 1], approach])
    pose[:3, 3] = row[13:16] + (row[3] - FINGERTIP_OFFSET) * approach
    return pose


def grasp_from_hand_pose(
    pose: np.ndarray,
    width: float,
    depth: float,
    score: float = 1.0,
    object_id: int = -1,
    height: float = FINGER_HEIGHT,
) -> np.ndarray:
    """The grasp row (17,) of a Panda hand pose whose fingertips reach ``depth`` beyond the grasp centre."""
    pose = np.asarray(pose, dtype=np.float64)
    hand = pose[:3, :3]
    approach = hand[:, 2]
    rotation = np.column_stack([approach, hand[:, 1], -hand[:, 0]])
    centre = pose[:3, 3] + (FINGERTIP_OFFSET - depth) * approach
    return make_grasps(score, width, depth, rotation[None], centre[None], object_id, height)[0]
