"""The grasp planner's point cloud: normals at occluding contours, against a ray-cast upright cylinder."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from raycast import cast, pixel_rays
from transdiff.geometry.camera import intrinsics_from_fov
from transdiff.grasp.cloud import depth_normals, occluding_contour, silhouette_normals
from transdiff.grasp.planner import PlannerConfig, plan_grasps
from transdiff.synth.scene import look_at

RADIUS, HEIGHT = 0.03, 0.10


@pytest.fixture(scope="module")
def cylinder_view():
    """Depth (160x120) of an upright cylinder (r 3 cm, 10 cm tall) on the table z = 0, seen from 50 degrees
    elevation and 0.55 m as the grasp benchmark's camera sees a glass; with the world points and hit ids."""
    width, height = 160, 120
    K = intrinsics_from_fov(width, height, np.radians(60.0), np.radians(47.0))
    elevation = np.radians(50.0)
    eye = 0.55 * np.array([np.cos(elevation), 0.0, np.sin(elevation)]) + [0.0, 0.0, 0.05]
    world_from_camera = look_at(eye, np.array([0.0, 0.0, 0.05]))
    v, u = np.mgrid[0:height, 0:width]
    origin, dirs = pixel_rays(K, world_from_camera, np.column_stack([u.ravel(), v.ravel()]).astype(float))
    cylinder = trimesh.creation.cylinder(radius=RADIUS, height=HEIGHT, sections=96)
    cylinder.apply_translation([0.0, 0.0, HEIGHT / 2])
    t, ids = cast(origin, dirs, [(cylinder, 1)])
    table = -origin[2] / dirs[:, 2]
    depth = np.where(ids == 1, t, table).reshape(height, width)
    points = (origin + depth.reshape(-1, 1) * dirs).reshape(height, width, 3)
    return depth, K, world_from_camera, (ids == 1).reshape(height, width), points


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


def _cylinder_contour_normals(points: np.ndarray, eye: np.ndarray) -> np.ndarray:
    """The cylinder's normal where the sight line grazes it, on the side of each point: horizontal, at the
    azimuth a with (cos a, sin a) . (R (cos a, sin a) - eye_xy) = 0, i.e. cos(a - b) = R / |eye_xy|."""
    bearing, reach = np.arctan2(eye[1], eye[0]), np.arccos(RADIUS / np.linalg.norm(eye[:2]))
    azimuth = np.arctan2(points[:, 1], points[:, 0])
    sides = np.array([bearing - reach, bearing + reach])[:, None]
    gap = np.abs(np.angle(np.exp(1j * (sides - azimuth))))
    chosen = np.where(gap[0] < gap[1], sides[0], sides[1])
    return np.column_stack([np.cos(chosen), np.sin(chosen), np.zeros_like(chosen)])


def test_contour_normals_are_the_cylinders_own_where_the_sight_line_grazes_it(cylinder_view):
    depth, K, world_from_camera, on_cylinder, points = cylinder_view
    normals, contour = occluding_contour(depth, K, step=1, max_jump=0.02)
    sides = contour & on_cylinder & (points[..., 2] > 0.01) & (points[..., 2] < HEIGHT - 0.01)
    assert sides.sum() >= 20  # both sides, over the height where the table behind is 2 cm farther or more
    assert not (contour & ~on_cylinder).any()  # the table behind has no contour
    rotation, eye = world_from_camera[:3, :3], world_from_camera[:3, 3]
    world = normals[sides] @ rotation.T
    rays = points[sides] - eye
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    np.testing.assert_allclose(
        np.sum(world * rays, axis=1), 0.0, atol=1e-9
    )  # perpendicular to the sight line
    truth = _cylinder_contour_normals(points[sides], eye)
    error = _angles_deg(world, truth)
    # the differenced normals, even turned by the planner's silhouette tilt, are those of a pixel's centre,
    # which on a glass 15 px wide sits well short of the grazing line
    differenced, _ = depth_normals(depth, K)
    tilted = silhouette_normals(differenced[sides] @ rotation.T, -rays, np.radians(25.0))
    tilted_error = _angles_deg(tilted, truth)
    assert np.percentile(error, 90) < 8.0, error  # measured: 3.8 degrees median
    assert np.median(tilted_error) > 15.0, tilted_error  # measured: 23 degrees


def test_a_glass_completed_too_flat_is_still_grasped_across_its_sides(cylinder_view):
    """A completion that keeps the glass's place but flattens it (every glass pixel at its median depth, no
    curvature towards the outline) leaves no antipodal pair in the differenced normals; the contour's normals give
    the hand the glass's sides, and it closes across the glass's width."""
    depth, K, world_from_camera, on_cylinder, _ = cylinder_view
    flat = np.where(on_cylinder, np.median(depth[on_cylinder]), depth)
    without = plan_grasps(flat, K, world_from_camera, PlannerConfig(contour_normals=False))
    with_contours = plan_grasps(flat, K, world_from_camera, PlannerConfig())
    assert without.stats.get("fallback") == 1.0 or len(without.grasps) == 0
    assert "fallback" not in with_contours.stats and len(with_contours.grasps) > 0
    best = with_contours.grasps[0]
    assert best[0] > 0  # a clean grasp's score
    assert 2 * RADIUS - 0.01 < best[1] < 2 * RADIUS + 0.02  # the opening: the glass's width and the margins
    # the same planner on the true (curved) depth is not harmed by the contour normals
    curved = plan_grasps(
        depth, K, world_from_camera, dataclasses.replace(PlannerConfig(), contour_normals=True)
    )
    assert "fallback" not in curved.stats and len(curved.grasps) > 0
