"""What a synthetic scene is, shared by the scene sampler, the physics, the renderer and the sensor model.

Conventions: the world frame has z up and the table top at z = 0; lengths are metres. A mesh is given in its own
object frame with its base on z = 0 and its axis along +z; ``pose`` places it in the world. The camera pose is
``world_from_camera`` in the OpenCV convention (x right, y down, z forward), with pinhole intrinsics ``K``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh


@dataclass
class GlassMaterial:
    """A smooth or rough dielectric: ``ior`` 1.45-1.55 for glasses, 1.49-1.59 for clear plastics (PMMA, PET, PC);
    ``tint`` is the transmittance colour in [0, 1]; ``roughness`` 0 means a perfectly smooth surface."""

    ior: float = 1.5
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    roughness: float = 0.0


@dataclass
class OpaqueMaterial:
    """A diffuse-plus-gloss material for distractors and for the opaque twin of a scene."""

    color: tuple[float, float, float] = (0.5, 0.5, 0.5)
    roughness: float = 0.5


@dataclass
class PlacedObject:
    name: str
    mesh: trimesh.Trimesh
    pose: np.ndarray  # (4, 4) world_from_object
    material: GlassMaterial | OpaqueMaterial
    instance_id: int  # 1..N, unique in the scene; 0 is the table and the background

    @property
    def transparent(self) -> bool:
        return isinstance(self.material, GlassMaterial)

    def world_mesh(self) -> trimesh.Trimesh:
        return self.mesh.copy().apply_transform(self.pose)


@dataclass
class Table:
    """A square slab whose top face is z = 0, textured with ``texture`` (h, w, 3) in [0, 1] over ``size`` metres."""

    texture: np.ndarray
    size: float = 1.6
    thickness: float = 0.03
    roughness: float = 0.6


@dataclass
class Wall:
    """A vertical wall facing the table: its plane lies ``distance`` metres from the table centre in the horizontal
    direction ``azimuth`` (radians from +x), textured with ``texture`` (h, w, 3) in [0, 1]."""

    azimuth: float
    distance: float
    texture: np.ndarray


@dataclass
class Room:
    """What lies around the table in a real frame: a floor ``floor_z`` metres from the table top (negative) and
    walls up to ``height`` above the floor; the environment map shows only where neither does."""

    floor_z: float
    floor_texture: np.ndarray
    walls: list[Wall]
    height: float = 2.6


@dataclass
class Light:
    """``kind`` is "point" (``position``, ``intensity`` in W/sr per channel) or "area" (a square emitter of side
    ``size`` at ``position`` facing the table, ``intensity`` radiance)."""

    kind: str
    position: tuple[float, float, float]
    intensity: tuple[float, float, float]
    size: float = 0.3


@dataclass
class Camera:
    K: np.ndarray  # (3, 3)
    width: int
    height: int
    world_from_camera: np.ndarray  # (4, 4), OpenCV axes

    @property
    def position(self) -> np.ndarray:
        return self.world_from_camera[:3, 3]


@dataclass
class Scene:
    objects: list[PlacedObject]
    table: Table
    camera: Camera
    lights: list[Light]
    #: (h, w, 3) equirectangular environment radiance: the room around the table, seen through and in the glass
    environment: np.ndarray
    seed: int = 0
    metadata: dict = field(default_factory=dict)
    #: the floor and walls around the table; None: the table alone before the environment map
    room: Room | None = None

    @property
    def glass(self) -> list[PlacedObject]:
        return [o for o in self.objects if o.transparent]


WORLD_UP = (0.0, 0.0, 1.0)


def look_at(eye: np.ndarray, target: np.ndarray, up: tuple[float, float, float] = WORLD_UP) -> np.ndarray:
    """world_from_camera (4, 4) of an OpenCV camera at ``eye`` looking at ``target`` (image 'up' toward ``up``)."""
    forward = target - eye
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up))
    if np.linalg.norm(right) < 1e-6:  # looking straight down: any horizontal right vector will do
        right = np.cross(forward, np.array([0.0, 1.0, 0.0]))
    right = right / np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, forward, eye
    return pose
