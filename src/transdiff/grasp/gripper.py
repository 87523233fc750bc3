"""The PyBullet world of a grasp scene and a free-floating Panda hand that executes grasps in it (VGN's simulator).

The hand is the ``panda_hand`` link and the two fingers of ``pybullet_data/franka_panda/panda.urdf``, written out
as a URDF of their own (:func:`hand_urdf`: the same meshes, joints, masses and finger contact settings, without
the arm). It is driven by a fixed constraint between the world and its base, moved in small steps; PyBullet
ignores URDF ``<mimic>``, so a ``JOINT_GEAR`` constraint keeps the fingers centred. Time step 1/240 s, 150 solver
iterations.

A grasp (:func:`execute_grasp`, a row in the world frame): the hand appears open at the pre-grasp pose
``pregrasp_distance`` back along the approach (any contact there is a failure), moves onto the grasp pose
(stopping at the first contact), closes, and lifts ``lift_height`` straight up. Success: the fingers touch an
object, are not closed on nothing (width above ``min_finger_width``), and that object rose by at least
``min_raise``. The held objects are then taken out of the world; the others settle, and any that left the table
are taken out too.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation

from transdiff.grasp.grasp_format import MAX_WIDTH, hand_pose
from transdiff.grasp.hand import PANDA_DIR
from transdiff.grasp.scenes import GraspScene
from transdiff.io import write_atomic
from transdiff.synth.physics import TIME_STEP, add_glass, add_table, pose_from_bullet

HAND_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger")
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
#: where the hand waits between attempts: far above the table, out of everything's way
PARK = np.array([0.0, 0.0, 2.0])


@dataclass
class GripperConfig:
    pregrasp_distance: float = 0.05
    lift_height: float = 0.1
    #: hand motion: waypoints this far apart (m), travelled at this speed (m/s)
    step_length: float = 0.002
    speed: float = 0.1
    close_seconds: float = 0.5
    #: the finger joints' effort limit in panda.urdf (N)
    finger_force: float = 20.0
    gear_max_force: float = 50.0
    hold_max_force: float = 300.0
    #: held = fingers on an object and at least this far apart (VGN: 10% of 0.08 m; a wine glass's stem is 7 mm)
    min_finger_width: float = 0.004
    #: ... and the object rose at least this much while lifting
    min_raise: float = 0.05
    #: an approach that touches something stops there and closes (VGN's clutter removal allows it)
    allow_contact: bool = True
    #: a contact point at most this far apart (m; negative = penetrating) is a touch
    contact_distance: float = 0.0005
    object_friction: float = 0.6
    table_friction: float = 0.8
    #: after an attempt the remaining objects settle for at most this long
    settle_seconds: float = 1.5


@dataclass
class AttemptOutcome:
    success: bool
    #: success, pregrasp_collision, approach_collision (allow_contact off), empty (closed on nothing), dropped
    reason: str
    held: list[int] = field(default_factory=list)
    #: the finger opening after the lift (m)
    width: float = 0.0
    #: objects that left the table during the attempt (taken out, not counted as removed)
    fallen: list[int] = field(default_factory=list)


def hand_urdf(out_dir: Path) -> Path:
    """``<out_dir>/panda_hand.urdf``: the hand and fingers of panda.urdf alone (collision meshes by absolute path,
    no visuals, no mimic tag). The base's inertial frame is put on the link frame, so that PyBullet's base pose is
    the hand pose of :mod:`transdiff.grasp.grasp_format`."""
    path = Path(out_dir) / "panda_hand.urdf"
    robot = ET.parse(PANDA_DIR / "panda.urdf").getroot()
    hand = ET.Element("robot", {"name": "panda_hand"})
    for link in robot.findall("link"):
        if link.get("name") not in HAND_LINKS:
            continue
        for visual in link.findall("visual"):
            link.remove(visual)
        for collision in link.findall("collision"):
            for material in collision.findall("material"):
                collision.remove(material)
            for mesh in collision.iter("mesh"):
                mesh.set("filename", str(PANDA_DIR / mesh.get("filename").removeprefix("package://")))
        if link.get("name") == "panda_hand":
            link.find("inertial").find("origin").set("xyz", "0 0 0")
        hand.append(link)
    for joint in robot.findall("joint"):
        if joint.get("name") in FINGER_JOINTS:
            for mimic in joint.findall("mimic"):
                joint.remove(mimic)
            hand.append(joint)
    text = ET.tostring(hand, encoding="unicode")
    if not path.is_file() or path.read_text() != text:
        write_atomic(path, lambda tmp: tmp.write_text(text))
    return path


def _quat(rotation: np.ndarray) -> list[float]:
    return Rotation.from_matrix(rotation).as_quat().tolist()


class PandaHand:
    """The free-floating hand in a PyBullet client."""

    def __init__(self, client: int, urdf: Path, config: GripperConfig):
        self.client, self.config = client, config
        self.body = pb.loadURDF(str(urdf), PARK.tolist(), physicsClientId=client)
        names = {
            pb.getJointInfo(self.body, j, physicsClientId=client)[1].decode(): j
            for j in range(pb.getNumJoints(self.body, physicsClientId=client))
        }
        self.fingers = [names[n] for n in FINGER_JOINTS]
        self.hold = pb.createConstraint(
            self.body, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0], [0, 0, 0], PARK.tolist(), physicsClientId=client
        )
        gear = pb.createConstraint(
            self.body,
            self.fingers[0],
            self.body,
            self.fingers[1],
            pb.JOINT_GEAR,
            [1, 0, 0],
            [0, 0, 0],
            [0, 0, 0],
            physicsClientId=client,
        )
        pb.changeConstraint(
            gear, gearRatio=-1, erp=0.1, maxForce=config.gear_max_force, physicsClientId=client
        )
        self.pose = np.eye(4)
        self.pose[:3, 3] = PARK

    def _drive(self, pose: np.ndarray) -> None:
        pb.changeConstraint(
            self.hold,
            jointChildPivot=pose[:3, 3].tolist(),
            jointChildFrameOrientation=_quat(pose[:3, :3]),
            maxForce=self.config.hold_max_force,
            physicsClientId=self.client,
        )
        self.pose = pose.copy()

    def _fingers_to(self, width: float) -> None:
        for joint in self.fingers:
            pb.setJointMotorControl2(
                self.body,
                joint,
                pb.POSITION_CONTROL,
                targetPosition=width / 2,
                force=self.config.finger_force,
                physicsClientId=self.client,
            )

    def reset(self, pose: np.ndarray, width: float) -> None:
        """Teleport the hand, open ``width``, and hold it there."""
        pb.resetBasePositionAndOrientation(
            self.body, pose[:3, 3].tolist(), _quat(pose[:3, :3]), physicsClientId=self.client
        )
        pb.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        for joint in self.fingers:
            pb.resetJointState(self.body, joint, width / 2, physicsClientId=self.client)
        self._fingers_to(width)
        self._drive(pose)

    def park(self) -> None:
        pose = np.eye(4)
        pose[:3, 3] = PARK
        self.reset(pose, MAX_WIDTH)

    def contacts(self) -> set[int]:
        """Bodies the hand touches now. PyBullet also lists pairs that are merely close (within its contact
        threshold, positive distance): only those within ``contact_distance`` count."""
        points = pb.getContactPoints(bodyA=self.body, physicsClientId=self.client)
        return {int(p[2]) for p in points if p[2] != self.body and p[8] <= self.config.contact_distance}

    def touching(self) -> set[int]:
        """Bodies the hand touches at its current pose (contact detection without stepping)."""
        pb.performCollisionDetection(physicsClientId=self.client)
        return self.contacts()

    def width(self) -> float:
        return float(
            sum(pb.getJointState(self.body, j, physicsClientId=self.client)[0] for j in self.fingers)
        )

    def move_linear(self, target: np.ndarray, abort_on_contact: bool) -> bool:
        """Move the hand in a straight line (orientation kept) to ``target`` (4, 4); True if it stopped on a
        contact."""
        start = self.pose[:3, 3].copy()
        distance = float(np.linalg.norm(target[:3, 3] - start))
        steps = max(1, int(np.ceil(distance / self.config.step_length)))
        substeps = max(1, round(distance / steps / self.config.speed / TIME_STEP))
        for k in range(1, steps + 1):
            pose = target.copy()
            pose[:3, 3] = start + (target[:3, 3] - start) * k / steps
            self._drive(pose)
            for _ in range(substeps):
                pb.stepSimulation(physicsClientId=self.client)
            if abort_on_contact and self.contacts():
                return True
        return False

    def close(self) -> None:
        self._fingers_to(0.0)
        for _ in range(int(self.config.close_seconds / TIME_STEP)):
            pb.stepSimulation(physicsClientId=self.client)


class GraspWorld:
    """A PyBullet client holding the table, the scene's glasses at their poses, and the hand."""

    def __init__(self, grasp_scene: GraspScene, hand_file: Path, config: GripperConfig | None = None):
        config = config or GripperConfig()
        self.config = config
        self.grasp_scene = grasp_scene
        self.client = pb.connect(pb.DIRECT)
        client = self.client
        pb.setGravity(0, 0, -9.81, physicsClientId=client)
        pb.setPhysicsEngineParameter(fixedTimeStep=TIME_STEP, numSolverIterations=150, physicsClientId=client)
        half = grasp_scene.scene.table.size / 2
        self.table_half = half
        self.table = add_table(client, half, config.table_friction)
        #: instance id -> PyBullet body
        self.bodies: dict[int, int] = {}
        for placed in grasp_scene.scene.objects:
            info = grasp_scene.objects[placed.instance_id]
            self.bodies[placed.instance_id] = add_glass(
                client,
                info.collision_file,
                info.centre_of_mass,
                info.mass,
                placed.pose,
                config.object_friction,
            )
        self.hand = PandaHand(client, hand_file, config)

    def __enter__(self) -> GraspWorld:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None

    def instance_of(self, body: int) -> int | None:
        return next((i for i, b in self.bodies.items() if b == body), None)

    def pose(self, instance_id: int) -> np.ndarray:
        """World pose (4, 4) of an object's mesh frame."""
        info = self.grasp_scene.objects[instance_id]
        position, quaternion = pb.getBasePositionAndOrientation(
            self.bodies[instance_id], physicsClientId=self.client
        )
        return pose_from_bullet(position, quaternion, info.centre_of_mass)

    def poses(self) -> dict[int, np.ndarray]:
        return {i: self.pose(i) for i in self.bodies}

    def remove(self, instance_ids) -> None:
        for i in instance_ids:
            pb.removeBody(self.bodies.pop(i), physicsClientId=self.client)

    def settle(self, max_seconds: float | None = None, rest_speed: float = 2e-3) -> list[int]:
        """Step until the objects rest; take out (and return) those that left the table."""
        max_seconds = self.config.settle_seconds if max_seconds is None else max_seconds
        resting = 0
        for _ in range(int(max_seconds / TIME_STEP)):
            pb.stepSimulation(physicsClientId=self.client)
            speeds = [
                max(np.linalg.norm(v) for v in pb.getBaseVelocity(b, physicsClientId=self.client))
                for b in self.bodies.values()
            ]
            resting = resting + 1 if max(speeds, default=0.0) < rest_speed else 0
            if resting >= 30:
                break
        fallen = [
            i
            for i in self.bodies
            if not (
                abs((p := self.pose(i)[:3, 3])[0]) < self.table_half
                and abs(p[1]) < self.table_half
                and p[2] > -0.01
            )
        ]
        self.remove(fallen)
        return fallen


def execute_grasp(world: GraspWorld, grasp: np.ndarray) -> AttemptOutcome:
    """Run one grasp (a 17-column row in the world frame). Held objects are taken out of the world; then the
    others settle, and those that left the table are taken out too (``outcome.fallen``)."""
    outcome = _attempt(world, grasp)
    world.hand.park()
    outcome.fallen = world.settle()
    return outcome


def _attempt(world: GraspWorld, grasp: np.ndarray) -> AttemptOutcome:
    config, hand = world.config, world.hand
    target = hand_pose(grasp)
    width = float(np.clip(grasp[1], 0.0, MAX_WIDTH))
    pregrasp = target.copy()
    pregrasp[:3, 3] -= config.pregrasp_distance * target[:3, 2]
    hand.reset(pregrasp, width)
    if hand.touching():
        return AttemptOutcome(False, "pregrasp_collision", width=width)
    if hand.move_linear(target, abort_on_contact=True) and not config.allow_contact:
        return AttemptOutcome(False, "approach_collision", width=width)
    start = {i: world.pose(i)[2, 3] for i in world.bodies}
    hand.close()
    lift = hand.pose.copy()
    lift[2, 3] += config.lift_height
    hand.move_linear(lift, abort_on_contact=False)
    opening = hand.width()
    touched = {world.instance_of(b) for b in hand.contacts()} - {None}
    held = sorted(i for i in touched if world.pose(i)[2, 3] - start[i] >= config.min_raise)
    if opening < config.min_finger_width:
        return AttemptOutcome(False, "empty", width=opening)
    if not held:
        return AttemptOutcome(False, "dropped" if touched else "empty", width=opening)
    world.remove(held)
    return AttemptOutcome(True, "success", held=held, width=opening)
