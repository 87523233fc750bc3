"""The support plane under the glassware, and the sensor's hits on the glass that stand in front of it.

depth2depth fills a deleted glass from its normals, and the tangent term ``<n_p, P(q) - P(p)>`` is homogeneous
in depth: scaling a glass's depths along their rays (``d -> s d``) leaves it at zero. Only the couplings at the
glass's outline fix ``s``, and a glass ringed by occlusion boundaries (no contact edge with the table) is held
by nothing but the weak floor of the boundary weight, so its surface floats: with ground-truth priors, glasses
without a contact edge came out 3.8 cm off (median) against 0.9 cm for those with one.

The sensor's own depth on a glass is a mix of holes, the surface behind and noisy hits on the glass. The surface
behind is, for glassware on a table, the table: the dominant plane of the raw depth off the glass (a RANSAC fit).
Raw depths on the glass that stand clearly in front of that plane are hits on the glass; as weak data they fix
the scale of a surface whose shape the normals give.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from transdiff.geometry.camera import backproject, backproject_valid


@dataclass(frozen=True)
class Plane:
    """``normal . X + offset = 0`` in the camera frame; the normal faces the camera (``offset > 0`` is the
    camera's height above the plane)."""

    normal: np.ndarray  # (3,) unit
    offset: float
    share: float  # fraction of the fitted points within the inlier threshold

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (metres) of points (..., 3) above the plane (toward the camera)."""
        return points @ self.normal + self.offset

    def as_array(self) -> np.ndarray:
        """``(a, b, c, d)``."""
        return np.append(self.normal, self.offset)


def fit_plane(
    points: np.ndarray, threshold: float = 0.01, iterations: int = 200, samples: int = 5000, seed: int = 0
) -> Plane | None:
    """The dominant plane of points (N, 3): the RANSAC plane through 3 points with the most points within
    ``threshold`` metres, refit to its inliers by least squares; None for fewer than 3 points."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 3:
        return None
    rng = np.random.default_rng(seed)
    subset = points[rng.choice(len(points), min(samples, len(points)), replace=False)]
    triples = subset[rng.integers(0, len(subset), (iterations, 3))]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    lengths = np.linalg.norm(normals, axis=1)
    keep = lengths > 1e-12
    if not keep.any():
        return None
    normals = normals[keep] / lengths[keep, None]
    offsets = -np.sum(normals * triples[keep, 0], axis=1)
    counts = (np.abs(subset @ normals.T + offsets) < threshold).sum(axis=0)
    best = int(np.argmax(counts))
    inliers = points[np.abs(points @ normals[best] + offsets[best]) < threshold]
    centre = inliers.mean(axis=0)
    normal = np.linalg.svd(inliers - centre, full_matrices=False)[2][-1]
    offset = -float(normal @ centre)
    if offset < 0:
        normal, offset = -normal, -offset
    share = float(np.mean(np.abs(points @ normal + offset) < threshold))
    return Plane(normal=normal, offset=offset, share=share)


@dataclass(frozen=True)
class SurfaceHitsConfig:
    """Which raw depths on glass are kept as weak data, and how weak (see :func:`surface_hits`).

    ``inlier_m``: support-plane inlier distance; ``min_share``: the least share of the kept raw depth that plane
    must hold to be taken for the support; ``min_height_m``: a raw depth on glass this far in front of the plane
    (above it) is taken for a hit on the glass, not the table seen through it; ``weight``: its data weight, relative
    to an observed pixel's; ``outlier_m``: a hit this far from the first solve is dropped before the second.
    """

    inlier_m: float = 0.01
    min_share: float = 0.2
    min_height_m: float = 0.01
    weight: float = 0.3
    outlier_m: float = 0.03

    def __post_init__(self) -> None:
        for name in ("inlier_m", "min_height_m", "outlier_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"surface_hits: {name} must be > 0 metres, got {getattr(self, name)}")
        for name in ("min_share", "weight"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"surface_hits: {name} must be in [0, 1], got {getattr(self, name)}")


def support_plane(observed_depth: np.ndarray, K: np.ndarray, config: SurfaceHitsConfig) -> Plane | None:
    """The plane of the observed depth (0 = not observed) that holds at least ``min_share`` of it, or None."""
    plane = fit_plane(backproject_valid(observed_depth, K), config.inlier_m)
    return plane if plane is not None and plane.share >= config.min_share else None


def surface_hits(
    raw_depth: np.ndarray, candidates: np.ndarray, K: np.ndarray, plane: Plane, config: SurfaceHitsConfig
) -> np.ndarray:
    """(H, W) bool: the ``candidates`` pixels whose raw depth lies at least ``min_height_m`` above the support
    plane. On glass a sensor returns holes, the surface behind (on the plane, for glassware on a table) and noisy
    hits on the glass itself; only the last stand in front of the plane."""
    above = plane.height(backproject(raw_depth, K)) >= config.min_height_m
    return candidates & (raw_depth > 0) & above
