"""Drop objects onto the table in PyBullet and let them settle, so scenes have physically plausible poses
(glasses upright or lying on their side, touching the table, none interpenetrating)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation

TIME_STEP = 1.0 / 240.0


@dataclass
class Body:
    """An object to drop: its collision mesh file (convex pieces, OBJ), mass, and starting world pose (4, 4)."""

    collision_file: Path
    mass: float
    pose: np.ndarray
    centre_of_mass: np.ndarray  # (3,) in the object frame


@dataclass
class StaticBox:
    """A box that does not move (a container's wall or floor): its world pose (4, 4) and half extents (3,)."""

    pose: np.ndarray
    half_extents: np.ndarray


def pose_from_bullet(position, quaternion, centre_of_mass: np.ndarray) -> np.ndarray:
    """PyBullet tracks the inertial frame (at the centre of mass); the scene wants the mesh frame."""
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_quat(quaternion).as_matrix()
    pose[:3, 3] = np.asarray(position) - pose[:3, :3] @ centre_of_mass
    return pose


def add_table(client: int, half_size: float, friction: float = 0.8) -> int:
    """A static 5 cm thick table whose top is the plane z = 0."""
    pose = np.eye(4)
    pose[2, 3] = -0.025
    slab = StaticBox(pose, np.array([half_size, half_size, 0.025]))
    return add_static_box(client, slab, friction)


def add_static_box(client: int, box: StaticBox, friction: float = 0.6) -> int:
    shape = pb.createCollisionShape(
        pb.GEOM_BOX, halfExtents=np.asarray(box.half_extents).tolist(), physicsClientId=client
    )
    body = pb.createMultiBody(
        0,
        shape,
        basePosition=box.pose[:3, 3].tolist(),
        baseOrientation=Rotation.from_matrix(box.pose[:3, :3]).as_quat().tolist(),
        physicsClientId=client,
    )
    pb.changeDynamics(body, -1, lateralFriction=friction, physicsClientId=client)
    return body


def add_glass(
    client: int,
    collision_file: str | Path,
    centre_of_mass: np.ndarray,
    mass: float,
    pose: np.ndarray,
    friction: float = 0.6,
) -> int:
    """A glass at ``pose`` (object frame -> world, 4x4). The body's frame is its centre of mass, so the collision
    mesh, given in the object frame, sits at -centre_of_mass in it."""
    shape = pb.createCollisionShape(
        pb.GEOM_MESH,
        fileName=str(collision_file),
        collisionFramePosition=(-np.asarray(centre_of_mass)).tolist(),
        physicsClientId=client,
    )
    rotation = pose[:3, :3]
    body = pb.createMultiBody(
        mass,
        shape,
        basePosition=(pose[:3, 3] + rotation @ centre_of_mass).tolist(),
        baseOrientation=Rotation.from_matrix(rotation).as_quat().tolist(),
        baseInertialFramePosition=[0, 0, 0],
        physicsClientId=client,
    )
    pb.changeDynamics(body, -1, lateralFriction=friction, rollingFriction=1e-3, physicsClientId=client)
    return body


def settle(
    bodies: list[Body],
    table_half_size: float,
    max_seconds: float = 4.0,
    rest_speed: float = 2e-3,
    static: tuple[StaticBox, ...] | list[StaticBox] = (),
) -> list[np.ndarray | None]:
    """Simulate until every body rests (or ``max_seconds``); returns final poses, None for a body off the table.
    ``static`` boxes stand on the table and do not move (a container the bodies fall into)."""
    client = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0, 0, -9.81, physicsClientId=client)
        pb.setPhysicsEngineParameter(fixedTimeStep=TIME_STEP, numSolverIterations=150, physicsClientId=client)
        add_table(client, table_half_size)
        for box in static:
            add_static_box(client, box)
        ids = [
            add_glass(client, body.collision_file, body.centre_of_mass, body.mass, body.pose)
            for body in bodies
        ]
        resting_steps = 0
        for _ in range(int(max_seconds / TIME_STEP)):
            pb.stepSimulation(physicsClientId=client)
            speeds = [
                max(np.linalg.norm(v) for v in pb.getBaseVelocity(i, physicsClientId=client)) for i in ids
            ]
            resting_steps = resting_steps + 1 if max(speeds, default=0.0) < rest_speed else 0
            if resting_steps >= 30:
                break
        poses: list[np.ndarray | None] = []
        for body, body_id in zip(bodies, ids, strict=True):
            position, quaternion = pb.getBasePositionAndOrientation(body_id, physicsClientId=client)
            on_table = (
                abs(position[0]) < table_half_size and abs(position[1]) < table_half_size and position[2] > 0
            )
            poses.append(pose_from_bullet(position, quaternion, body.centre_of_mass) if on_table else None)
        return poses
    finally:
        pb.disconnect(client)
