"""An independent ray caster for the tests (Moller-Trumbore in numpy): no Mitsuba, no trimesh ray backend."""

from __future__ import annotations

import numpy as np
import trimesh


def cast(origin: np.ndarray, dirs: np.ndarray, meshes: list[tuple[trimesh.Trimesh, int]], chunk: int = 256):
    """Ray parameter t and mesh id of the first hit of rays ``origin + t * dirs`` (dirs (N, 3), not normalised:
    with camera-z-unit directions t is the camera z); t = inf and id = -1 where nothing is hit."""
    best = np.full(len(dirs), np.inf)
    ids = np.full(len(dirs), -1, dtype=np.int32)
    for mesh, mesh_id in meshes:
        tri = mesh.triangles
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        s = origin - tri[:, 0]
        q = np.cross(s, e1)
        for start in range(0, len(dirs), chunk):
            d = dirs[start : start + chunk]
            p = np.cross(d[:, None], e2[None])
            det = np.einsum("tj,rtj->rt", e1, p)
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / det
                a = np.einsum("tj,rtj->rt", s, p) * inv
                b = np.einsum("rj,tj->rt", d, q) * inv
                t = np.einsum("tj,tj->t", e2, q)[None] * inv
            hit = (np.abs(det) > 1e-12) & (a >= 0) & (b >= 0) & (a + b <= 1) & (t > 1e-6)
            t = np.where(hit, t, np.inf).min(axis=1)
            closer = t < best[start : start + chunk]
            best[start : start + chunk][closer] = t[closer]
            ids[start : start + chunk][closer] = mesh_id
    return best, ids


def pixel_rays(
    K: np.ndarray, world_from_camera: np.ndarray, pixels_uv: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World origin and camera-z-unit directions of the rays through pixel centres (u, v) = integer indices."""
    rays = np.column_stack([pixels_uv, np.ones(len(pixels_uv))]) @ np.linalg.inv(K).T
    return world_from_camera[:3, 3], rays @ world_from_camera[:3, :3].T
