"""Pinhole-camera helpers; pure functions on intrinsics, shared by readers, models and the grasp simulator."""

from __future__ import annotations

import numpy as np
import torch


def scale_intrinsics(K: np.ndarray | torch.Tensor, from_size: tuple[int, int], to_size: tuple[int, int]):
    """Rescale a 3x3 intrinsics matrix for an image resized from ``from_size`` to ``to_size`` (both (H, W)).

    Pixel centres stay pixel centres: u' + 0.5 = s (u + 0.5), so cx' = s (cx + 0.5) - 0.5. This matches the
    'nearest-exact' and half-pixel bilinear resampling used for the images, so depth and K stay consistent.
    """
    (h0, w0), (h1, w1) = from_size, to_size
    sx, sy = w1 / w0, h1 / h0
    scaled = K.clone() if isinstance(K, torch.Tensor) else np.array(K, dtype=np.float64, copy=True)
    scaled[..., 0, 0] = K[..., 0, 0] * sx
    scaled[..., 1, 1] = K[..., 1, 1] * sy
    scaled[..., 0, 1] = K[..., 0, 1] * sx
    scaled[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
    scaled[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return scaled


def intrinsics_from_fov(width: int, height: int, fov_x: float, fov_y: float) -> np.ndarray:
    """K of an ideal pinhole camera with the given full fields of view (radians), principal point at the centre."""
    fx = width / (2.0 * np.tan(fov_x / 2.0))
    fy = height / (2.0 * np.tan(fov_y / 2.0))
    return np.array([[fx, 0.0, (width - 1) / 2.0], [0.0, fy, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def pixel_rays(K: np.ndarray, height: int, width: int) -> np.ndarray:
    """(H, W, 3) camera-frame rays ``K^-1 [u, v, 1]`` of every pixel centre (z = 1; skew handled)."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    return _rays(K, v, u, np.ones((height, width)))


def _rays(K: np.ndarray, v: np.ndarray, u: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(..., 3) points at depth ``z`` on the rays ``K^-1 [u, v, 1]`` of pixels (v, u) (skew handled)."""
    K = np.asarray(K, dtype=np.float64)
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x * z, y * z, z], axis=-1)


def backproject(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame points (H, W, 3) of a depth image (z = depth; pixel (u, v) on the ray ``K^-1 [u, v, 1]``)."""
    return pixel_rays(K, *depth.shape) * np.asarray(depth, dtype=np.float64)[..., None]


def backproject_valid(depth: np.ndarray, K: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Camera-frame points (N, 3) of the ``valid`` pixels (default: depth > 0), row-major: ``backproject(depth,
    K)[valid]`` without the rays of the other pixels (a 1280x720 frame's cloud in a tenth of the time)."""
    depth = np.asarray(depth)
    v, u = np.nonzero(depth > 0 if valid is None else valid)
    return _rays(K, v, u, depth[v, u].astype(np.float64))


def project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel coordinates (..., 2) as (u, v) of camera-frame points (..., 3) with z > 0: the inverse of
    :func:`backproject` (skew handled)."""
    points, K = np.asarray(points, dtype=np.float64), np.asarray(K, dtype=np.float64)
    x, y = points[..., 0] / points[..., 2], points[..., 1] / points[..., 2]
    return np.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=-1)
