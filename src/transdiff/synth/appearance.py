"""Procedural table textures and environments: varied enough that a network cannot learn one background."""

from __future__ import annotations

import cv2
import numpy as np

TEXTURE_KINDS = ("wood", "checker", "noise", "stripes", "plain")


def _palette(rng: np.random.Generator) -> np.ndarray:
    """Two related colours in [0, 1]: a base and a darker or lighter variation."""
    base = rng.uniform(0.15, 0.9, 3)
    return np.stack([base, np.clip(base * rng.uniform(0.5, 1.4, 3), 0, 1)])


def _smooth_noise(size: int, scale: float, rng: np.random.Generator) -> np.ndarray:
    noise = cv2.GaussianBlur(rng.standard_normal((size, size)).astype(np.float32), (0, 0), scale)
    return (noise - noise.min()) / (np.ptp(noise) + 1e-9)


def table_texture(rng: np.random.Generator, size: int = 512) -> np.ndarray:
    """(size, size, 3) float32 in [0, 1]: wood grain, checker, blotchy noise, stripes, or a plain colour."""
    kind = TEXTURE_KINDS[rng.integers(len(TEXTURE_KINDS))]
    a, b = _palette(rng)
    v, u = np.mgrid[0:size, 0:size].astype(np.float32) / size
    if kind == "wood":
        warp = _smooth_noise(size, size / 16, rng)
        t = 0.5 + 0.5 * np.sin(2 * np.pi * (rng.uniform(8, 30) * v + 4 * warp))
    elif kind == "checker":
        cells = rng.integers(6, 24)
        t = ((np.floor(u * cells) + np.floor(v * cells)) % 2).astype(np.float32)
    elif kind == "noise":
        t = _smooth_noise(size, rng.uniform(2, 12), rng)
    elif kind == "stripes":
        t = (np.sin(2 * np.pi * rng.uniform(5, 25) * (u * np.cos(rng.uniform(0, np.pi)) + v)) > 0).astype(
            np.float32
        )
    else:
        t = 0.15 * _smooth_noise(size, 20, rng)
    image = a[None, None] * (1 - t[..., None]) + b[None, None] * t[..., None]
    grain = rng.normal(0, 0.02, (size, size, 1)).astype(np.float32)
    return np.clip(image + grain, 0, 1).astype(np.float32)


def environment_map(rng: np.random.Generator, width: int = 256, height: int = 128) -> np.ndarray:
    """(height, width, 3) float32 equirectangular radiance of a room: a floor-to-ceiling gradient with a few
    bright windows and lamps, which the glass reflects and refracts."""
    elevation = np.linspace(1, -1, height, dtype=np.float32)[:, None, None]  # +1 top row (up), -1 bottom
    floor, ceiling = rng.uniform(0.05, 0.35, 3), rng.uniform(0.3, 0.9, 3)
    image = floor + (ceiling - floor) * (0.5 + 0.5 * elevation)
    image = np.broadcast_to(image, (height, width, 3)).copy()
    for _ in range(rng.integers(1, 4)):
        x0, y0 = rng.integers(0, width), rng.integers(height // 8, height // 2)
        w, h = rng.integers(width // 20, width // 6), rng.integers(height // 12, height // 4)
        image[y0 : y0 + h, x0 : x0 + w] = rng.uniform(2.0, 6.0) * rng.uniform(0.8, 1.0, 3)
    return image.astype(np.float32)
