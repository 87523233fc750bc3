"""Analytic toy scenes written in ClearGrasp's real-set layout: data for smoke runs, tests and CI.

Spheres and upright cylinders of "glass" stand on a textured table seen from 0.5-0.9 m, oblique to top-down.
Depth, normals and masks are exact (ray casts against the analytic shapes); the RGB shows the table refracted
through the objects with Fresnel-like rims; the raw depth has the failures of a real sensor on glass (holes,
the depth of the table behind, noisy hits). Not a benchmark: the physically based generator is for that.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml
from tqdm import tqdm

from transdiff.io import write_atomic, write_exr, write_image

log = logging.getLogger(__name__)

WALL_DEPTH = 2.0
SPLIT_SEED_OFFSET = {"train": 0, "val": 1_000_003, "test": 2_000_003}


@dataclass(frozen=True)
class ToySceneConfig:
    width: int = 160
    height: int = 120
    fov_x_degrees: float = 60.0
    min_objects: int = 1
    max_objects: int = 4
    hole_fraction: tuple[float, float] = (0.3, 0.7)
    see_through_fraction: tuple[float, float] = (0.2, 0.6)


def _intrinsics(config: ToySceneConfig) -> np.ndarray:
    fx = config.width / (2 * np.tan(np.radians(config.fov_x_degrees) / 2))
    return np.array([[fx, 0, (config.width - 1) / 2], [0, fx, (config.height - 1) / 2], [0, 0, 1.0]])


def _rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Camera rays with z = 1 (so the ray parameter is the depth), shape (H, W, 3)."""
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], axis=-1)


def _hit_plane(rays, point, normal):
    denominator = rays @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (point @ normal) / denominator
    return np.where((denominator < -1e-6) & (t > 0), t, np.inf)


def _hit_sphere(rays, centre, radius):
    a = (rays**2).sum(-1)
    b = rays @ centre
    disc = b**2 - a * (centre @ centre - radius**2)
    with np.errstate(invalid="ignore"):
        t = (b - np.sqrt(disc)) / a
    t = np.where((disc > 0) & (t > 0), t, np.inf)
    normals = rays * t[..., None] - centre
    return t, normals / radius


def _hit_cylinder(rays, base, axis, radius, height):
    """Closest hit of an upright, capped cylinder (side or top cap) and its outward normal."""
    ray_axial = rays @ axis
    ray_perp = rays - ray_axial[..., None] * axis
    w = -base
    w_perp = w - (w @ axis) * axis
    a = (ray_perp**2).sum(-1)
    b = ray_perp @ w_perp
    c = w_perp @ w_perp - radius**2
    disc = b**2 - a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(disc)) / a
    along = t_side * ray_axial + w @ axis
    t_side = np.where((disc > 0) & (t_side > 0) & (along >= 0) & (along <= height), t_side, np.inf)
    top = base + height * axis
    with np.errstate(divide="ignore", invalid="ignore"):
        t_cap = (top @ axis) / ray_axial
    points = rays * t_cap[..., None] - top
    radial = ((points - (points @ axis)[..., None] * axis) ** 2).sum(-1)
    t_cap = np.where((t_cap > 0) & (radial <= radius**2) & (ray_axial < 0), t_cap, np.inf)
    with np.errstate(invalid="ignore"):
        side_points = rays * np.where(np.isfinite(t_side), t_side, 0.0)[..., None] - base
    side_normals = side_points - (side_points @ axis)[..., None] * axis
    side_normals /= np.linalg.norm(side_normals, axis=-1, keepdims=True).clip(1e-9)
    use_cap = t_cap < t_side
    normals = np.where(use_cap[..., None], axis, side_normals)
    return np.minimum(t_side, t_cap), normals


def _texture(coords: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random checker/stripe texture with colour noise, evaluated at 2-D surface coordinates (metres)."""
    scale = rng.uniform(20, 60)
    colours = rng.uniform(0.1, 0.9, size=(2, 3))
    pattern = (np.floor(coords[..., 0] * scale) + np.floor(coords[..., 1] * scale * rng.choice([0, 1]))) % 2
    image = colours[pattern.astype(int)]
    return np.clip(image + rng.normal(0, 0.03, image.shape), 0, 1)


def _blobs(shape, rng, fraction):
    """A spatially coherent random mask covering about ``fraction`` of the pixels."""
    field = cv2.GaussianBlur(rng.normal(size=shape).astype(np.float32), (0, 0), 2.0)
    return field < np.quantile(field, fraction)


def render_toy_scene(seed: int, config: ToySceneConfig = ToySceneConfig()) -> dict[str, np.ndarray]:
    """One scene: rgb (H, W, 3), raw_depth, gt_depth (H, W) metres, mask (H, W) bool, normals (H, W, 3) OpenCV,
    K (3, 3). Deterministic for a seed."""
    rng = np.random.default_rng(seed)
    K = _intrinsics(config)
    rays = _rays(K, config.width, config.height)
    elevation = np.radians(rng.uniform(40, 90))
    up = np.array([0.0, -np.cos(elevation), -np.sin(elevation)])
    distance = rng.uniform(0.5, 0.9)
    centre = np.array([0.0, 0.0, distance])
    e1 = np.cross(up, [0.0, 0.0, 1.0]) if abs(up[2]) < 0.999 else np.array([1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)

    t_table = _hit_plane(rays, centre, up)
    t_table = np.where(t_table < WALL_DEPTH, t_table, np.inf)
    t_wall = np.full(t_table.shape, WALL_DEPTH)
    background_depth = np.minimum(t_table, t_wall)
    on_table = np.isfinite(t_table) & (t_table <= t_wall)
    points = rays * background_depth[..., None]
    table_uv = np.stack([(points - centre) @ e1, (points - centre) @ e2], -1)
    background_rgb = np.where(
        on_table[..., None], _texture(table_uv, rng), _texture(points[..., :2] * 0.3, rng) * 0.6 + 0.2
    )
    background_normals = np.where(on_table[..., None], up, np.array([0.0, 0.0, -1.0]))

    depth, normals = background_depth.copy(), np.broadcast_to(background_normals, rays.shape).copy()
    instance = np.zeros(depth.shape, np.int32)
    placed: list[tuple[np.ndarray, float]] = []
    for index in range(rng.integers(config.min_objects, config.max_objects + 1)):
        radius = rng.uniform(0.03, 0.06)
        for _ in range(20):
            foot = centre + rng.uniform(-0.1, 0.1) * e1 + rng.uniform(-0.08, 0.08) * e2
            if all(np.linalg.norm(foot - f) > radius + r + 0.01 for f, r in placed):
                break
        else:
            continue
        placed.append((foot, radius))
        if rng.random() < 0.4:
            t, n = _hit_sphere(rays, foot + radius * up, radius)
        else:
            t, n = _hit_cylinder(rays, foot, up, radius, rng.uniform(0.07, 0.16))
        closer = t < depth
        depth[closer], normals[closer], instance[closer] = t[closer], n[closer], index + 1
    mask = instance > 0

    # Glass RGB: the background seen through a refracting surface, darkened, with bright rims and a highlight.
    facing = np.abs((normals * -rays / np.linalg.norm(rays, axis=-1, keepdims=True)).sum(-1))
    strength = rng.uniform(6, 14)
    map_x = (np.arange(config.width)[None, :] + strength * normals[..., 0]).astype(np.float32)
    map_y = (np.arange(config.height)[:, None] + strength * normals[..., 1]).astype(np.float32)
    refracted = cv2.remap(
        background_rgb.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR, cv2.BORDER_REFLECT
    )
    tint = rng.uniform(0.8, 1.0, 3)
    light = np.array([0.3, -0.6, -0.75])
    light /= np.linalg.norm(light)
    highlight = np.clip(normals @ light, 0, 1) ** 40
    glass = refracted * tint * 0.85 + 0.5 * (1 - facing)[..., None] ** 3 + highlight[..., None]
    rgb = np.where(mask[..., None], np.clip(glass, 0, 1), background_rgb).astype(np.float32)

    # Sensor: quantised, depth-dependent noise everywhere; on glass, holes, see-through and noisy hits.
    noise = rng.normal(0, 1, depth.shape) * 0.0015 * depth**2
    raw = np.round((depth + noise) * 1000) / 1000
    holes = _blobs(depth.shape, rng, rng.uniform(*config.hole_fraction)) & mask
    see_through = _blobs(depth.shape, rng, rng.uniform(*config.see_through_fraction)) & mask & ~holes
    raw[see_through] = background_depth[see_through]
    noisy = mask & ~holes & ~see_through
    raw[noisy] += rng.normal(0, 0.01, noisy.sum())
    raw[holes] = 0.0
    return {
        "rgb": rgb,
        "raw_depth": raw.astype(np.float32),
        "gt_depth": depth.astype(np.float32),
        "mask": mask,
        "normals": normals.astype(np.float32),
        "opaque_rgb": np.where(mask[..., None], 0.3 + 0.6 * facing[..., None], background_rgb).astype(
            np.float32
        ),
        "K": K,
    }


def write_cleargrasp_real_sample(directory: Path, sample_id: str, scene: dict[str, np.ndarray]) -> None:
    """Write one scene with ClearGrasp's real-set file names (normals in its y-up, z-to-camera frame)."""
    stem = directory / sample_id
    write_image(f"{stem}-opaque-rgb-img.jpg", scene["opaque_rgb"])
    write_exr(f"{stem}-transparent-depth-img.exr", scene["raw_depth"])
    write_exr(f"{stem}-opaque-depth-img.exr", scene["gt_depth"])
    write_exr(f"{stem}-normals.exr", scene["normals"] * np.array([1.0, -1.0, -1.0]))
    write_image(f"{stem}-mask.png", (scene["mask"] * 255).astype(np.uint8))
    # the RGB last: the reader lists a sample by its RGB, so an interrupted write never lists a partial sample
    write_image(f"{stem}-transparent-rgb-img.jpg", scene["rgb"])


def write_toy_cleargrasp(
    root: str | Path,
    counts: dict[str, int] | None = None,
    seed: int = 0,
    config: ToySceneConfig = ToySceneConfig(),
) -> Path:
    """Write ``root/real-<split>/toy/`` folders in ClearGrasp's real layout; complete samples are kept on re-runs."""
    root = Path(root)
    counts = counts or {"train": 32, "val": 8, "test": 8}
    K = _intrinsics(config)
    total = sum(counts.values())
    with tqdm(total=total, desc=f"toy ClearGrasp scenes -> {root}", unit="scene") as progress:
        for split, count in counts.items():
            directory = root / f"real-{split}" / "toy"
            directory.mkdir(parents=True, exist_ok=True)
            intrinsics = {
                "camera_name": "toy",
                "xres": config.width,
                "yres": config.height,
                "fx": float(K[0, 0]),
                "fy": float(K[1, 1]),
                "cx": float(K[0, 2]),
                "cy": float(K[1, 2]),
            }
            write_atomic(
                directory / "camera_intrinsics.yaml",
                lambda tmp, d=intrinsics: tmp.write_text(yaml.safe_dump(d)),
            )
            for i in range(count):
                sample_id = f"{i:09d}"
                if not (directory / f"{sample_id}-transparent-rgb-img.jpg").is_file():
                    scene = render_toy_scene(seed + SPLIT_SEED_OFFSET[split] + i, config)
                    write_cleargrasp_real_sample(directory, sample_id, scene)
                progress.update()
    return root


class ToyClearGraspData:
    """``prepare`` hook of the data module: writes the toy set under its root unless it is already complete."""

    def __init__(
        self, counts: dict[str, int] | None = None, seed: int = 0, width: int = 160, height: int = 120
    ):
        self.counts = dict(counts) if counts else None
        self.seed = seed
        self.config = ToySceneConfig(width=width, height=height)

    def __call__(self, root: str | Path) -> None:
        write_toy_cleargrasp(root, self.counts, self.seed, self.config)
