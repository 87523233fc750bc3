"""Seeded scenes for the grasp benchmark: 1-5 of the 8 known glasses on a table, and a wrist camera.

The glasses are the generator's own (:func:`transdiff.synth.generate.glass_variant`: a shape, one of
``variants_per_shape`` fixed proportions, the same meshes and cached V-HACD decompositions as the training set);
materials, table texture, lights and environment come from the generator's samplers too, so that the pictures a
learned method sees here look like its training data. Two layouts:

- ``packed`` (default): every glass upright with a random yaw, centres within ``half_extent`` of the table centre,
  bounding circles at least ``clearance`` apart (rejection sampling; a glass that finds no free spot is left out);
- ``pile``: dropped from stacked heights, a share of them on their side, as the generator drops them.

Both are settled in PyBullet (:func:`transdiff.synth.physics.settle`). Scene ``i`` of a benchmark depends only on
``(seed, i)`` and the config (:func:`scene_seeds`), so a scene can be rebuilt alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from transdiff.geometry.camera import intrinsics_from_fov, project
from transdiff.synth import glassware
from transdiff.synth.appearance import environment_map, table_texture
from transdiff.synth.generate import drop_pose, glass_material, glass_variant, sample_lights
from transdiff.synth.physics import Body, settle
from transdiff.synth.scene import Camera, PlacedObject, Scene, Table, look_at

#: kg / m^3 of what the glasses are made of (ShapeSpec.substance)
DENSITY = {"soda-lime glass": 2500.0, "borosilicate glass": 2230.0, "PET": 1380.0}
MODES = ("packed", "pile")


@dataclass
class GraspSceneConfig:
    min_objects: int = 1
    max_objects: int = 5
    #: shapes to draw from (default: the generator's 8 known shapes, the paper's 8 objects)
    shapes: tuple[str, ...] = glassware.KNOWN_SHAPES
    #: proportions per shape; 6 = the cpu profile's, so the benchmark's glasses are those of its training set
    variants_per_shape: int = 6
    mode: str = "packed"
    #: glass centres lie within this half-width (m) of the table centre
    half_extent: float = 0.14
    #: packed: the least gap (m) between the bounding circles of two glasses (room for a finger)
    clearance: float = 0.04
    #: pile: the chance that a glass is dropped on its side
    side_probability: float = 0.25
    table_size: float = 1.6
    # the wrist camera: one view per round, from above and to the side (from higher up, a glass shows little
    # besides its rim, and single-view silhouettes of its walls, where fingers go, fall out of sight)
    width: int = 320
    height: int = 240
    horizontal_fov_deg: float = 60.0
    min_distance: float = 0.45
    max_distance: float = 0.6
    min_elevation_deg: float = 40.0
    max_elevation_deg: float = 60.0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"unknown scene mode {self.mode!r}; use one of {', '.join(MODES)}")
        unknown = [s for s in self.shapes if s not in glassware.SHAPES]
        if unknown:
            raise ValueError(f"unknown glass shapes {unknown}; known: {', '.join(glassware.SHAPES)}")
        if not 1 <= self.min_objects <= self.max_objects:
            raise ValueError(
                f"need 1 <= min_objects <= max_objects, got {self.min_objects}, {self.max_objects}"
            )
        self.shapes = tuple(self.shapes)


@dataclass
class GraspObject:
    """What the simulator needs of a placed glass beyond the render: its collision file, mass, centre of mass."""

    instance_id: int
    shape: str
    variant: int
    collision_file: Path
    mass: float
    centre_of_mass: np.ndarray


@dataclass
class GraspScene:
    index: int
    seed: int
    scene: Scene
    objects: dict[int, GraspObject] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return f"scene{self.index:04d}"


def scene_seeds(seed: int, num_scenes: int) -> list[int]:
    """The seed of every scene of a benchmark: scene i depends only on (seed, i)."""
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(num_scenes)]


def camera_intrinsics(config: GraspSceneConfig) -> np.ndarray:
    """Square pixels, centred principal point: the generator's camera model."""
    fov_x = np.radians(config.horizontal_fov_deg)
    fov_y = 2 * np.arctan(np.tan(fov_x / 2) * config.height / config.width)
    return intrinsics_from_fov(config.width, config.height, fov_x, fov_y)


def _radius(mesh: trimesh.Trimesh) -> float:
    return float(np.max(np.linalg.norm(mesh.vertices[:, :2], axis=1)))


def _packed_poses(rng: np.random.Generator, meshes: list[trimesh.Trimesh], config: GraspSceneConfig):
    """Upright poses with random yaw and no overlap; None for a glass that found no free spot in 200 tries."""
    placed: list[tuple[np.ndarray, float]] = []
    poses: list[np.ndarray | None] = []
    for mesh in meshes:
        radius, pose = _radius(mesh), None
        for _ in range(200):
            xy = rng.uniform(-config.half_extent, config.half_extent, 2)
            if all(np.linalg.norm(xy - c) >= radius + r + config.clearance for c, r in placed):
                pose = trimesh.transformations.rotation_matrix(rng.uniform(0, 2 * np.pi), [0, 0, 1])
                pose[:2, 3] = xy
                placed.append((xy, radius))
                break
        poses.append(pose)
    return poses


def build_scene(config: GraspSceneConfig, seed: int, cache_dir: Path, index: int = 0) -> GraspScene:
    """Sample, place and settle one scene and its camera (deterministic for a seed)."""
    rng = np.random.default_rng(seed)
    count = int(rng.integers(config.min_objects, config.max_objects + 1))
    drawn = []
    for _ in range(count):
        name = str(config.shapes[rng.integers(len(config.shapes))])
        variant = int(rng.integers(config.variants_per_shape))
        drawn.append((name, variant, glass_variant(name, variant), glass_material(name, rng)))
    if config.mode == "packed":
        poses = _packed_poses(rng, [mesh for _, _, mesh, _ in drawn], config)
    else:
        poses = [
            drop_pose(rng, mesh, config.half_extent, 0.01 + 0.12 * i, rng.random() < config.side_probability)
            for i, (_, _, mesh, _) in enumerate(drawn)
        ]
    kept = [(d, p) for d, p in zip(drawn, poses, strict=True) if p is not None]
    bodies = []
    for (name, _, mesh, _), pose in kept:
        density = DENSITY[glassware.SHAPES[name].substance]
        collision = glassware.collision_obj(mesh, cache_dir)
        bodies.append(Body(collision, float(mesh.volume * density), pose, np.asarray(mesh.center_mass)))
    settled = settle(bodies, config.table_size / 2)
    objects, extra = [], {}
    for ((name, variant, mesh, material), _), body, pose in zip(kept, bodies, settled, strict=True):
        if pose is None:  # fell off the table while settling (pile mode)
            continue
        instance_id = len(objects) + 1
        objects.append(PlacedObject(f"{name}#{variant}", mesh, pose, material, instance_id))
        extra[instance_id] = GraspObject(
            instance_id, name, variant, body.collision_file, body.mass, body.centre_of_mass
        )
    if not objects:
        raise RuntimeError(f"scene seed {seed}: no glass stayed on the table")
    table = Table(table_texture(rng), size=config.table_size)
    centre = np.mean([o.pose[:3, 3] for o in objects], axis=0)
    target = np.array([centre[0], centre[1], 0.04]) + np.append(rng.normal(0, 0.02, 2), 0.0)
    elevation = np.radians(rng.uniform(config.min_elevation_deg, config.max_elevation_deg))
    azimuth = rng.uniform(0, 2 * np.pi)
    distance = rng.uniform(config.min_distance, config.max_distance)
    direction = np.array(
        [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
    )
    camera = _framing_camera(config, objects, target, direction, distance)
    scene = Scene(objects, table, camera, sample_lights(rng), environment_map(rng), seed=seed)
    return GraspScene(index, seed, scene, extra)


def _framing_camera(config: GraspSceneConfig, objects, target, direction, distance) -> Camera:
    """The camera at ``distance`` along ``direction`` from ``target``, backed off until every glass is in the
    picture with a margin (a wrist camera's capture pose sees the whole workspace)."""
    K = camera_intrinsics(config)
    corners = np.vstack([trimesh.bounds.corners(o.world_mesh().bounds) for o in objects])
    margin = 0.05 * min(config.width, config.height)
    for _ in range(20):
        pose = look_at(target + distance * direction, target)
        local = (corners - pose[:3, 3]) @ pose[:3, :3]
        uv = project(local, K)
        if (
            np.all(local[:, 2] > 0.1)
            and np.all(uv >= margin)
            and np.all(uv <= [config.width - 1 - margin, config.height - 1 - margin])
        ):
            break
        distance *= 1.08
    return Camera(K, config.width, config.height, pose)


def with_poses(grasp_scene: GraspScene, poses: dict[int, np.ndarray]) -> Scene:
    """The scene with only the objects in ``poses`` (instance id -> world pose), at those poses: what the camera
    sees after some glasses were removed and others pushed."""
    scene = grasp_scene.scene
    objects = [
        PlacedObject(o.name, o.mesh, poses[o.instance_id], o.material, o.instance_id)
        for o in scene.objects
        if o.instance_id in poses
    ]
    return Scene(
        objects, scene.table, scene.camera, scene.lights, scene.environment, scene.seed, scene.metadata
    )
