"""The point cloud a grasp planner works on: a depth image back-projected into the world frame, with normals
that face the camera and are turned at silhouettes (see :mod:`transdiff.grasp.planner`, steps 1-2)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from transdiff.geometry.camera import backproject, pixel_rays, project
from transdiff.geometry.silhouette import across_outline


class CloudSettings(Protocol):
    """The fields of :class:`~transdiff.grasp.planner.PlannerConfig` (their one owner) that shape the cloud."""

    normal_step_px: int
    max_depth_jump: float
    min_height: float
    workspace_half: float
    workspace_top: float
    silhouette_tilt_deg: float
    contour_normals: bool


def _one_sided(points: np.ndarray, depth: np.ndarray, axis: int, step: int, max_jump: float):
    """Difference vectors along an image axis: forward or backward, whichever jumps less in depth."""
    forward = np.roll(points, -step, axis=axis) - points
    backward = points - np.roll(points, step, axis=axis)
    d_forward = np.abs(np.roll(depth, -step, axis=axis) - depth)
    d_backward = np.abs(depth - np.roll(depth, step, axis=axis))
    valid_f = (np.roll(depth, -step, axis=axis) > 0) & (d_forward < max_jump)
    valid_b = (np.roll(depth, step, axis=axis) > 0) & (d_backward < max_jump)
    n = depth.shape[axis]
    index = np.arange(n)
    edge_f = np.expand_dims(index >= n - step, axis=1 - axis)
    edge_b = np.expand_dims(index < step, axis=1 - axis)
    valid_f &= ~edge_f
    valid_b &= ~edge_b
    use_forward = valid_f & (~valid_b | (d_forward <= d_backward))
    diff = np.where(use_forward[..., None], forward, backward)
    return diff, valid_f | valid_b


def depth_normals(depth: np.ndarray, K: np.ndarray, step: int = 1, max_jump: float = 0.02):
    """Camera-frame unit normals (H, W, 3) facing the camera, and where they are defined (H, W) bool."""
    points = backproject(depth, K)
    du, valid_u = _one_sided(points, depth, 1, step, max_jump)
    dv, valid_v = _one_sided(points, depth, 0, step, max_jump)
    normals = np.cross(dv, du)
    valid = valid_u & valid_v & (depth > 0)
    normals = np.where(valid[..., None], normals, 0.0)
    normals /= np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)
    # a 3x3 mean of the unit normals (only the defined ones), renormalised
    padded = np.pad(normals, ((1, 1), (1, 1), (0, 0)))
    h, w = depth.shape
    smooth = sum(padded[dy : dy + h, dx : dx + w] for dy in range(3) for dx in range(3))
    norm = np.linalg.norm(smooth, axis=-1, keepdims=True)
    valid &= norm[..., 0] > 1e-6
    return np.where(valid[..., None], smooth / np.maximum(norm, 1e-12), 0.0), valid


def silhouette_normals(normals: np.ndarray, to_camera: np.ndarray, max_tilt: float) -> np.ndarray:
    """Normals (N, 3) turned by up to ``max_tilt`` radians away from the camera, in the plane of the normal and
    the line of sight, but never past perpendicular to it: ``n = cos(a) u + sin(a) c`` (``c`` toward the camera,
    ``u`` perpendicular to it) becomes ``cos(a') u + sin(a') c`` with ``a' = max(a - max_tilt, 0)``."""
    along = np.sum(normals * to_camera, axis=1)
    perpendicular = normals - along[:, None] * to_camera
    length = np.linalg.norm(perpendicular, axis=1)
    tilt = np.arctan2(along, length)
    turned = np.where(tilt > 0, np.maximum(tilt - max_tilt, 0.0), tilt)
    u = perpendicular / np.maximum(length, 1e-12)[:, None]
    out = np.cos(turned)[:, None] * u + np.sin(turned)[:, None] * to_camera
    return np.where((length > 1e-9)[:, None], out, normals)


def occluding_contour(depth: np.ndarray, K: np.ndarray, step: int, max_jump: float):
    """Where a surface is seen to its grazing edge, and its normal there: camera-frame unit normals (H, W, 3)
    and the contour pixels (H, W) bool.

    A pixel is on an occluding contour when a neighbour ``step`` pixels away (of the 4) sees something farther by
    more than ``max_jump`` (a hole in the depth is no evidence). At a smooth surface's occluding contour the normal
    is perpendicular to the line of sight and points away from the surface, across the contour in the image, so
    it is set from the image direction of the farther neighbours and the ray alone, not from differences of a
    depth that has no support on the far side."""
    h, w = depth.shape
    outward = np.zeros((h, w, 2))
    padded = np.pad(depth, step)  # beyond the image: no depth, so no evidence
    for dv, du in ((0, step), (0, -step), (step, 0), (-step, 0)):
        neighbour = padded[step + dv : step + dv + h, step + du : step + du + w]
        farther = (depth > 0) & (neighbour > 0) & (neighbour - depth > max_jump)
        outward[farther] += (du, dv)
    contour = np.linalg.norm(outward, axis=-1) > 0
    v, u = np.nonzero(contour)
    ray = pixel_rays(K, h, w)[v, u]
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    normal = np.zeros((h, w, 3))
    normal[v, u] = across_outline(outward[v, u], ray, K)
    return normal, contour


@dataclass
class PointCloud:
    """Object points of a depth image in the world frame, with their normals and pixels."""

    points: np.ndarray  # (N, 3)
    normals: np.ndarray  # (N, 3)
    pixels: np.ndarray  # (N, 2) (v, u)
    contact_normals: np.ndarray  # (N, 3) the normals turned away from the camera (see silhouette_normals)
    uncertainty: np.ndarray | None  # (N,) metres
    camera_position: np.ndarray  # (3,)
    K: np.ndarray
    camera_from_world: np.ndarray  # (4, 4)
    object_pixels: np.ndarray  # (H, W) bool: valid depth above the table

    def object_share(self, start: np.ndarray, end: np.ndarray, samples: int = 9) -> float:
        """Share of the pixels seen along the segment start-end (world points) that show object surface."""
        t = np.linspace(0.1, 0.9, samples)[:, None]
        points = start + t * (end - start)
        local = points @ self.camera_from_world[:3, :3].T + self.camera_from_world[:3, 3]
        in_front = local[:, 2] > 0
        uv = project(np.where(in_front[:, None], local, [0.0, 0.0, 1.0]), self.K)
        u, v = np.round(uv).astype(int).T
        h, w = self.object_pixels.shape
        inside = in_front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        hits = np.zeros(samples, bool)
        hits[inside] = self.object_pixels[v[inside], u[inside]]
        return float(hits.mean())


def point_cloud(
    depth: np.ndarray,
    K: np.ndarray,
    world_from_camera: np.ndarray,
    config: CloudSettings,
    uncertainty: np.ndarray | None = None,
) -> PointCloud:
    """The objects' points of a depth image (valid depth above ``min_height``, inside the workspace) in the
    world frame, with normals, pixels and the per-pixel ``uncertainty`` of the method (if any)."""
    depth = np.where(np.isfinite(depth), depth, 0.0)
    normals, valid = depth_normals(depth, K, config.normal_step_px, config.max_depth_jump)
    rotation, origin = world_from_camera[:3, :3], world_from_camera[:3, 3]
    points = backproject(depth, K) @ rotation.T + origin
    objects = (
        (depth > 0)
        & (points[..., 2] > config.min_height)
        & (points[..., 2] < config.workspace_top)
        & (np.abs(points[..., 0]) < config.workspace_half)
        & (np.abs(points[..., 1]) < config.workspace_half)
    )
    inside = objects & valid
    v, u = np.nonzero(inside)
    world_normals = normals[v, u] @ rotation.T
    to_camera = origin - points[v, u]
    to_camera /= np.maximum(np.linalg.norm(to_camera, axis=1, keepdims=True), 1e-12)
    contact_normals = silhouette_normals(world_normals, to_camera, np.radians(config.silhouette_tilt_deg))
    if config.contour_normals:
        normals_at_contour, contour = occluding_contour(
            depth, K, config.normal_step_px, config.max_depth_jump
        )
        on_contour = contour[v, u]
        contact_normals[on_contour] = normals_at_contour[v, u][on_contour] @ rotation.T
    return PointCloud(
        points=points[v, u],
        normals=world_normals,
        pixels=np.column_stack([v, u]),
        contact_normals=contact_normals,
        uncertainty=None if uncertainty is None else np.asarray(uncertainty, dtype=np.float64)[v, u],
        camera_position=origin.copy(),
        K=np.asarray(K, dtype=np.float64),
        camera_from_world=np.linalg.inv(world_from_camera),
        object_pixels=objects,
    )
