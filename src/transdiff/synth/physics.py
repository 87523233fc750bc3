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


def _pose_from_bullet(position, quaternion, centre_of_mass: np.ndarray) -> np.ndarray:
    """PyBullet tracks the inertial frame (at the centre of mass); the scene wants the mesh frame."""
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_quat(quaternion).as_matrix()
    pose[:3, 3] = np.asarray(position) - pose[:3, :3] @ centre_of_mass
    return pose


def settle(
    bodies: list[Body],
    table_half_size: float,
    max_seconds: float = 4.0,
    rest_speed: float = 2e-3,
) -> list[np.ndarray | None]:
    """Simulate until every body rests (or ``max_seconds``); returns final poses, None for a body off the table."""
    client = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0, 0, -9.81, physicsClientId=client)
        pb.setPhysicsEngineParameter(fixedTimeStep=TIME_STEP, numSolverIterations=150, physicsClientId=client)
        table = pb.createCollisionShape(
            pb.GEOM_BOX, halfExtents=[table_half_size, table_half_size, 0.025], physicsClientId=client
        )
        table_id = pb.createMultiBody(0, table, basePosition=[0, 0, -0.025], physicsClientId=client)
        pb.changeDynamics(table_id, -1, lateralFriction=0.8, physicsClientId=client)
        ids = []
        for body in bodies:
            # the body's frame is its centre of mass; the collision mesh, given in the object frame, sits at -com
            shape = pb.createCollisionShape(
                pb.GEOM_MESH,
                fileName=str(body.collision_file),
                collisionFramePosition=(-body.centre_of_mass).tolist(),
                physicsClientId=client,
            )
            rotation = body.pose[:3, :3]
            position = body.pose[:3, 3] + rotation @ body.centre_of_mass
            body_id = pb.createMultiBody(
                body.mass,
                shape,
                basePosition=position.tolist(),
                baseOrientation=Rotation.from_matrix(rotation).as_quat().tolist(),
                baseInertialFramePosition=[0, 0, 0],
                physicsClientId=client,
            )
            pb.changeDynamics(body_id, -1, lateralFriction=0.6, rollingFriction=1e-3, physicsClientId=client)
            ids.append(body_id)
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
            poses.append(_pose_from_bullet(position, quaternion, body.centre_of_mass) if on_table else None)
        return poses
    finally:
        pb.disconnect(client)
