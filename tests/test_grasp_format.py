"""GraspNet's 17-column grasp rows and the Panda hand pose: conversions both ways, frames, validation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from transdiff.grasp.grasp_format import (
    FINGERTIP_OFFSET,
    GRASP_COLUMNS,
    check_grasps,
    grasp_from_hand_pose,
    hand_pose,
    make_grasps,
    rotation_from_axes,
    transform_grasps,
)


def _random_grasp(rng: np.random.Generator) -> np.ndarray:
    rotation = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    return make_grasps(0.7, 0.06, 0.03, rotation[None], rng.normal(0, 0.2, (1, 3)), object_id=3)[0]


def test_the_format_has_graspnets_17_columns():
    assert len(GRASP_COLUMNS) == 17
    assert GRASP_COLUMNS[:4] == ("score", "width", "height", "depth")
    assert GRASP_COLUMNS[-1] == "object_id"


def test_grasp_to_hand_pose_and_back():
    rng = np.random.default_rng(0)
    for _ in range(10):
        grasp = _random_grasp(rng)
        pose = hand_pose(grasp)
        assert np.allclose(pose[:3, :3].T @ pose[:3, :3], np.eye(3), atol=1e-9)
        assert np.linalg.det(pose[:3, :3]) == pytest.approx(1.0)
        back = grasp_from_hand_pose(pose, width=grasp[1], depth=grasp[3], score=grasp[0], object_id=3)
        assert np.allclose(back, grasp, atol=1e-9)


def test_hand_axes_follow_the_grasp():
    """The hand's z is the approach, its y the closing direction; the fingertips reach depth past the centre."""
    rotation = rotation_from_axes([0.0, 0.0, -1.0], [1.0, 0.0, 0.0])  # top-down, closing along world x
    centre = np.array([0.1, -0.2, 0.15])
    grasp = make_grasps(1.0, 0.05, 0.02, rotation[None], centre[None])[0]
    pose = hand_pose(grasp)
    assert np.allclose(pose[:3, 2], [0, 0, -1])
    assert np.allclose(pose[:3, 1], [1, 0, 0])
    fingertips = pose[:3, 3] + FINGERTIP_OFFSET * pose[:3, 2]
    assert np.allclose(fingertips, centre + [0, 0, -0.02])


def test_transform_grasps_moves_rows_between_frames():
    rng = np.random.default_rng(1)
    grasps = np.stack([_random_grasp(rng) for _ in range(4)])
    world_from_camera = np.eye(4)
    world_from_camera[:3, :3] = Rotation.from_euler("xyz", [0.3, -1.0, 2.0]).as_matrix()
    world_from_camera[:3, 3] = [0.5, -0.1, 0.7]
    world = transform_grasps(grasps, world_from_camera)
    # the hand pose commutes with the change of frame
    assert np.allclose(world_from_camera @ hand_pose(grasps[1]), hand_pose(world[1]), atol=1e-9)
    back = transform_grasps(world, np.linalg.inv(world_from_camera))
    assert np.allclose(back, grasps, atol=1e-9)
    assert np.array_equal(world[:, :4], grasps[:, :4]) and np.array_equal(world[:, 16], grasps[:, 16])


def test_bad_rows_are_refused():
    with pytest.raises(ValueError, match="17"):
        check_grasps(np.zeros((2, 16)))
    row = make_grasps(1.0, 0.05, 0.02, np.eye(3)[None], np.zeros((1, 3)))
    row[0, 4] = 2.0
    with pytest.raises(ValueError, match="orthonormal"):
        check_grasps(row)
    with pytest.raises(ValueError, match="parallel"):
        rotation_from_axes([0, 0, 1], [0, 0, 2])
