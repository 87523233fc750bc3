"""A CPU antipodal grasp sampler on the point cloud of a (completed) depth image; numpy and scipy only.

1. **Point cloud** (:func:`point_cloud`): the depth back-projected with K and moved to the world frame by the
   camera pose; points above the table (``min_height``) inside the workspace are the objects. The table itself
   (z = 0) is known and checked analytically.
2. **Normals** (:func:`depth_normals`): from the depth image, ``cross(dP/dv, dP/du)`` with one-sided differences
   ``normal_step_px`` apart that take the side with the smaller depth jump (so a silhouette gets the normal of
   its own surface, not of the jump), averaged over 3x3 pixels; they face the camera by construction. A camera
   sees a curved surface only up to short of its grazing edge, so normals at silhouettes lean toward it; for the
   friction-cone tests they may turn up to ``silhouette_tilt_deg`` away from it (:func:`silhouette_normals`).
3. **Antipodal sampling**: seed points are drawn on the objects; a seed's partner is the point (no farther than
   the hand opens) whose connecting line lies best inside both friction cones (half-angle ``atan(friction)``,
   about the seed's inward and the partner's outward normal). That line is the closing axis; hand approaches are
   tried around it, from the camera's side (``min_view_alignment``) and never from below (``max_approach_up``).
4. **Checks**, per candidate and insertion depth (deepest first): the points between the fingers (the closing
   region: from the palm to the fingertips, the fingers' height across) give the two contact sets, the extremes
   along the closing axis; the hand is centred on them (the gear keeps the fingers centred), and opens to their
   span plus ``width_margin`` on each side, which must fit the hand (the width check). Both contact sets must face
   their finger within the friction cone (the friction-cone test) and extend ``min_contact_length`` along the
   fingers, and the image must show object surface between them (``min_object_between``: not two slivers of a
   glass with holes or the table seen through it in between). The convex hulls of the palm and the open fingers, swept from the pre-grasp pose to the grasp, must
   hold no point of the cloud and stay above the table (the collision checks).
5. **Score**: friction-cone margin, contact length along the fingers, approach from above, points between the
   fingers; minus ``uncertainty_weight`` times the mean uncertainty (m) at the contacts when the depth method
   gives one (TransDiff's), so that grasps avoid contacts on surfaces the method is unsure of.
6. **Fallback** (``fallback``, on by default): when no candidate passes every check, the planner still commits to
   its best guesses, those that pass the hard checks (points between the fingers, width, table, collisions) and
   fail the fewest others, each failed check costing 1 of score (so a fallback grasp scores below 0 in the logs).
   A learned planner (the paper's GraspNet) always proposes its best grasp, so that poor depth shows in the
   success rate; ``fallback=false`` makes the planner refuse instead, which ends the round.

Grasps come out in GraspNet's 17-column format (:mod:`transdiff.grasp.grasp_format`) in the camera frame, best
first; the object id column is the majority instance at the contacts when a segmentation is passed (the
simulator's labels, for the logs: the planner never uses them), else -1.

A learned planner (GraspNet with graspnet-baseline's CUDA code and weights) plugs in through the same call,
``planner(depth, K, world_from_camera, uncertainty, segmentation) -> PlanResult``, as
``GraspRollout(config, planner=...)``; none ships here, as its operators need CUDA and its weights a download.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, cKDTree

from transdiff.geometry.camera import backproject
from transdiff.grasp.grasp_format import (
    FINGER_JOINT_Z,
    FINGERTIP_OFFSET,
    MAX_WIDTH,
    empty_grasps,
    make_grasps,
    transform_grasps,
)


@dataclass
class PlannerConfig:
    #: surface points drawn as first contacts
    num_seeds: int = 300
    #: approach directions tried around each closing axis
    approach_angles: int = 12
    #: how far the fingertips reach beyond the contact line (m), tried deepest first
    depths: tuple[float, ...] = (0.035, 0.025, 0.015, 0.005)
    #: Coulomb friction the planner assumes (the cone's half-angle is atan(friction))
    friction: float = 0.5
    #: free space left beside each contact when the hand opens (m)
    width_margin: float = 0.005
    #: the contact span must be at least this (m), and leave 2 x width_margin within the 0.08 m opening
    min_span: float = 0.004
    #: points between the fingers needed for a grasp
    min_points: int = 12
    #: points this close (m) to an extreme along the closing axis are its contacts
    contact_band: float = 0.004
    #: each contact set must extend this far (m) along the fingers: a grasp on the fingertips' corner slips
    min_contact_length: float = 0.01
    #: the share of pixels along the segment between the two contacts (seen in the image) that must show object
    #: surface (depth, above the table): evidence of one object between the fingers, not two slivers with a hole
    #: or the table between them
    min_object_between: float = 0.7
    #: cloud points within this distance (m) outside a hand hull count as a collision
    collision_margin: float = 0.002
    #: this many colliding points are tolerated (sensor speckle)
    collision_points: int = 0
    #: the swept hand must stay this high (m) above the table top
    table_margin: float = 0.003
    #: the hand starts this far (m) back along the approach (as the executor does)
    pregrasp_distance: float = 0.05
    #: points higher than this (m) above the table are objects
    min_height: float = 0.004
    #: the workspace: |x|, |y| below this (m) and z below ``workspace_top``
    workspace_half: float = 0.35
    workspace_top: float = 0.5
    normal_step_px: int = 1
    #: single-view silhouettes: a camera sees a curved surface only up to short of its grazing edge, so the normals
    #: it measures there lean toward it by 10-35 degrees; for the friction-cone test a normal may be turned up to
    #: this many degrees away from the camera (never past perpendicular to the view)
    silhouette_tilt_deg: float = 25.0
    #: neighbours farther apart than this in depth (m) give no normal
    max_depth_jump: float = 0.02
    #: an approach direction's z component is at most this (no grasps from below)
    max_approach_up: float = 0.3
    #: approach . (camera -> grasp) at least this: the hand comes from the side the camera saw
    min_view_alignment: float = -0.2
    #: candidates fully checked at most, and grasps returned at most
    max_evaluations: int = 600
    max_grasps: int = 20
    #: when no candidate passes every check, return those that pass the hard ones (points between the fingers,
    #: width, table, collisions) with the fewest failed others, their score lowered by 1 per failed check: the
    #: planner then commits to its best guess, as GraspNet does in the paper; false: no grasp (the round ends)
    fallback: bool = True
    #: score penalty per metre of mean uncertainty at the contacts (0: ignore the uncertainty); a method without
    #: uncertainty is unaffected
    uncertainty_weight: float = 20.0
    #: reject grasps whose contacts' mean uncertainty exceeds this (m); None: no limit
    max_contact_uncertainty: float | None = None
    #: score weights: friction-cone margin, contact length along the fingers (full at 3 cm), approach from above,
    #: points between the fingers (full at 50)
    weights: tuple[float, float, float, float] = (0.4, 0.3, 0.2, 0.1)
    seed: int = 0


@dataclass
class PlanResult:
    grasps: np.ndarray  # (N, 17) camera frame, best first
    seconds: float
    stats: dict[str, float] = field(default_factory=dict)
    K: np.ndarray | None = None  # the intrinsics of the depth image the grasps were planned on


# --- geometry of depth images --------------------------------------------------------------------------------


def _one_sided(points: np.ndarray, depth: np.ndarray, axis: int, step: int, max_jump: float):
    """Difference vectors along an image axis: forward or backward, whichever jumps less in depth."""
    forward = np.roll(points, -step, axis=axis) - points
    backward = points - np.roll(points, step, axis=axis)
    d_forward = np.abs(np.roll(depth, -step, axis=axis) - depth)
    d_backward = np.abs(depth - np.roll(depth, step, axis=axis))
    valid_f = (np.roll(depth, -step, axis=axis) > 0) & (d_forward < max_jump)
    valid_b = (np.roll(depth, step, axis=axis) > 0) & (d_backward < max_jump)
    n = depth.shape[axis]
    index = np.arange(n)
    edge_f = np.expand_dims(index >= n - step, axis=1 - axis)
    edge_b = np.expand_dims(index < step, axis=1 - axis)
    valid_f &= ~edge_f
    valid_b &= ~edge_b
    use_forward = valid_f & (~valid_b | (d_forward <= d_backward))
    diff = np.where(use_forward[..., None], forward, backward)
    return diff, valid_f | valid_b


def depth_normals(depth: np.ndarray, K: np.ndarray, step: int = 1, max_jump: float = 0.02):
    """Camera-frame unit normals (H, W, 3) facing the camera, and where they are defined (H, W) bool."""
    points = backproject(depth, K)
    du, valid_u = _one_sided(points, depth, 1, step, max_jump)
    dv, valid_v = _one_sided(points, depth, 0, step, max_jump)
    normals = np.cross(dv, du)
    valid = valid_u & valid_v & (depth > 0)
    normals = np.where(valid[..., None], normals, 0.0)
    normals /= np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)
    # a 3x3 mean of the unit normals (only the defined ones), renormalised
    padded = np.pad(normals, ((1, 1), (1, 1), (0, 0)))
    h, w = depth.shape
    smooth = sum(padded[dy : dy + h, dx : dx + w] for dy in range(3) for dx in range(3))
    norm = np.linalg.norm(smooth, axis=-1, keepdims=True)
    valid &= norm[..., 0] > 1e-6
    return np.where(valid[..., None], smooth / np.maximum(norm, 1e-12), 0.0), valid


def silhouette_normals(normals: np.ndarray, to_camera: np.ndarray, max_tilt: float) -> np.ndarray:
    """Normals (N, 3) turned by up to ``max_tilt`` radians away from the camera, in the plane of the normal and
    the line of sight, but never past perpendicular to it: ``n = cos(a) u + sin(a) c`` (``c`` toward the camera,
    ``u`` perpendicular to it) becomes ``cos(a') u + sin(a') c`` with ``a' = max(a - max_tilt, 0)``."""
    along = np.sum(normals * to_camera, axis=1)
    perpendicular = normals - along[:, None] * to_camera
    length = np.linalg.norm(perpendicular, axis=1)
    tilt = np.arctan2(along, length)
    turned = np.where(tilt > 0, np.maximum(tilt - max_tilt, 0.0), tilt)
    u = perpendicular / np.maximum(length, 1e-12)[:, None]
    out = np.cos(turned)[:, None] * u + np.sin(turned)[:, None] * to_camera
    return np.where((length > 1e-9)[:, None], out, normals)


@dataclass
class PointCloud:
    """Object points of a depth image in the world frame, with their normals and pixels."""

    points: np.ndarray  # (N, 3)
    normals: np.ndarray  # (N, 3)
    pixels: np.ndarray  # (N, 2) (v, u)
    contact_normals: np.ndarray  # (N, 3) the normals turned away from the camera (see silhouette_normals)
    uncertainty: np.ndarray | None  # (N,) metres
    camera_position: np.ndarray  # (3,)
    K: np.ndarray
    camera_from_world: np.ndarray  # (4, 4)
    object_pixels: np.ndarray  # (H, W) bool: valid depth above the table

    def object_share(self, start: np.ndarray, end: np.ndarray, samples: int = 9) -> float:
        """Share of the pixels seen along the segment start-end (world points) that show object surface."""
        t = np.linspace(0.1, 0.9, samples)[:, None]
        points = start + t * (end - start)
        local = points @ self.camera_from_world[:3, :3].T + self.camera_from_world[:3, 3]
        uv = local[:, :2] / np.maximum(local[:, 2:], 1e-9) * [self.K[0, 0], self.K[1, 1]] + self.K[:2, 2]
        u, v = np.round(uv).astype(int).T
        h, w = self.object_pixels.shape
        inside = (local[:, 2] > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        hits = np.zeros(samples, bool)
        hits[inside] = self.object_pixels[v[inside], u[inside]]
        return float(hits.mean())


def point_cloud(
    depth: np.ndarray,
    K: np.ndarray,
    world_from_camera: np.ndarray,
    config: PlannerConfig | None = None,
    uncertainty: np.ndarray | None = None,
) -> PointCloud:
    config = config or PlannerConfig()
    depth = np.where(np.isfinite(depth), depth, 0.0)
    normals, valid = depth_normals(depth, K, config.normal_step_px, config.max_depth_jump)
    rotation, origin = world_from_camera[:3, :3], world_from_camera[:3, 3]
    points = backproject(depth, K) @ rotation.T + origin
    objects = (
        (depth > 0)
        & (points[..., 2] > config.min_height)
        & (points[..., 2] < config.workspace_top)
        & (np.abs(points[..., 0]) < config.workspace_half)
        & (np.abs(points[..., 1]) < config.workspace_half)
    )
    inside = objects & valid
    v, u = np.nonzero(inside)
    world_normals = normals[v, u] @ rotation.T
    to_camera = origin - points[v, u]
    to_camera /= np.maximum(np.linalg.norm(to_camera, axis=1, keepdims=True), 1e-12)
    return PointCloud(
        points=points[v, u],
        normals=world_normals,
        pixels=np.column_stack([v, u]),
        contact_normals=silhouette_normals(world_normals, to_camera, np.radians(config.silhouette_tilt_deg)),
        uncertainty=None if uncertainty is None else np.asarray(uncertainty, dtype=np.float64)[v, u],
        camera_position=origin.copy(),
        K=np.asarray(K, dtype=np.float64),
        camera_from_world=np.linalg.inv(world_from_camera),
        object_pixels=objects,
    )


# --- the hand ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HandGeometry:
    """Convex hulls of the Panda hand in its own frame, swept from the pre-grasp pose to the grasp pose:
    ``(normals (k, 3), offsets (k,))`` with ``normals @ p + offsets <= 0`` inside. A finger's hull is given
    closed (q = 0); at opening q the left one moves by +q along y, the right one by -q."""

    palm: tuple[np.ndarray, np.ndarray]
    left: tuple[np.ndarray, np.ndarray]
    right: tuple[np.ndarray, np.ndarray]
    palm_vertices: np.ndarray
    left_vertices: np.ndarray
    right_vertices: np.ndarray
    palm_front: float  # z of the palm's face toward the fingers
    pad_half_height: float  # half the fingers' extent along the hand's x
    reach: float  # radius around the grasp centre that holds the swept hand


def _swept_hull(vertices: np.ndarray, distance: float):
    swept = np.vstack([vertices, vertices - [0.0, 0.0, distance]])
    hull = ConvexHull(swept)
    return (hull.equations[:, :3], hull.equations[:, 3]), swept[hull.vertices]


@functools.cache
def hand_geometry(pregrasp_distance: float = 0.05) -> HandGeometry:
    from transdiff.grasp.gripper import PANDA_DIR

    def vertices(name: str) -> np.ndarray:
        mesh = trimesh.load(PANDA_DIR / "meshes" / "collision" / f"{name}.obj", force="mesh")
        return np.asarray(mesh.convex_hull.vertices, dtype=np.float64)

    palm = vertices("hand")
    finger = vertices("finger") + [0.0, 0.0, FINGER_JOINT_Z]
    mirrored = finger * [-1.0, -1.0, 1.0]  # the right finger is the left one turned half a turn about z
    palm_planes, palm_swept = _swept_hull(palm, pregrasp_distance)
    left_planes, left_swept = _swept_hull(finger, pregrasp_distance)
    right_planes, right_swept = _swept_hull(mirrored, pregrasp_distance)
    everything = np.vstack(
        [palm_swept, left_swept + [0, MAX_WIDTH / 2, 0], right_swept - [0, MAX_WIDTH / 2, 0]]
    )
    return HandGeometry(
        palm=palm_planes,
        left=left_planes,
        right=right_planes,
        palm_vertices=palm_swept,
        left_vertices=left_swept,
        right_vertices=right_swept,
        palm_front=float(palm[:, 2].max()),
        pad_half_height=0.009,
        reach=float(np.linalg.norm(everything - [0, 0, FINGERTIP_OFFSET], axis=1).max()) + 0.01,
    )


def _inside(points: np.ndarray, planes: tuple[np.ndarray, np.ndarray], shift_y: float, margin: float):
    normals, offsets = planes
    # a hull moved by +shift_y along y: n . (p - s e_y) + b <= 0
    return np.all(points @ normals.T + (offsets - normals[:, 1] * shift_y) <= margin, axis=1)


def hand_collides(
    local: np.ndarray, opening: float, hand: HandGeometry, margin: float, tolerated: int = 0
) -> bool:
    """Whether hand-frame points fall in the swept palm or either open finger (each opening/2 off centre)."""
    half = opening / 2
    count = 0
    for planes, shift in ((hand.palm, 0.0), (hand.left, half), (hand.right, -half)):
        count += int(_inside(local, planes, shift, margin).sum())
        if count > tolerated:
            return True
    return False


def hand_below_table(
    rotation: np.ndarray, origin: np.ndarray, opening: float, hand: HandGeometry, margin: float
) -> bool:
    half = opening / 2
    lowest = min(
        float(((vertices + [0.0, shift, 0.0]) @ rotation.T + origin)[:, 2].min())
        for vertices, shift in (
            (hand.palm_vertices, 0.0),
            (hand.left_vertices, half),
            (hand.right_vertices, -half),
        )
    )
    return lowest < margin


# --- the sampler ---------------------------------------------------------------------------------------------


def _perpendicular_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


def _opposite_contact(cloud: PointCloud, tree: cKDTree, seed: int, config: PlannerConfig, cos_cone: float):
    """The best second contact for a seed: a point of the cloud no farther than the hand opens, such that the line
    between them lies in both friction cones (the seed's about its inward normal, the other's about its outward
    normal). Returns ``(other, line direction, quality)`` (quality = the smaller cosine), or None."""
    p, inward = cloud.points[seed], -cloud.contact_normals[seed]
    longest = MAX_WIDTH - 2 * config.width_margin
    near = np.asarray(tree.query_ball_point(p, longest))
    if len(near) == 0:
        return None
    offset = cloud.points[near] - p
    distance = np.linalg.norm(offset, axis=1)
    keep = distance > config.min_span
    if not keep.any():
        return None
    near, line = near[keep], offset[keep] / distance[keep, None]
    quality = np.minimum(line @ inward, np.sum(line * cloud.contact_normals[near], axis=1))
    best = int(np.argmax(quality))
    if quality[best] < cos_cone:
        return None
    return int(near[best]), line[best], float(quality[best])


def plan_grasps(
    depth: np.ndarray,
    K: np.ndarray,
    world_from_camera: np.ndarray,
    config: PlannerConfig | None = None,
    uncertainty: np.ndarray | None = None,
    segmentation: np.ndarray | None = None,
) -> PlanResult:
    """Antipodal grasps on the depth image's point cloud (see the module docstring), camera frame, best first."""
    config = config or PlannerConfig()
    started = time.perf_counter()
    cloud = point_cloud(depth, K, world_from_camera, config, uncertainty)
    stats = {"points": float(len(cloud.points)), "evaluated": 0.0, "candidates": 0.0}
    if len(cloud.points) < config.min_points:
        return PlanResult(empty_grasps(), time.perf_counter() - started, stats, K)
    rng = np.random.default_rng(config.seed)
    hand = hand_geometry(config.pregrasp_distance)
    tree = cKDTree(cloud.points)
    cos_cone = float(np.cos(np.arctan(config.friction)))
    seeds = rng.choice(len(cloud.points), size=min(config.num_seeds, len(cloud.points)), replace=False)

    candidates = []  # (prescore, centre, approach, closing)
    for seed in seeds:
        found = _opposite_contact(cloud, tree, int(seed), config, cos_cone)
        if found is None:
            continue
        other, closing, quality = found
        centre = (cloud.points[seed] + cloud.points[other]) / 2
        view = centre - cloud.camera_position
        view /= np.linalg.norm(view)
        e1, e2 = _perpendicular_basis(closing)
        angles = 2 * np.pi * (np.arange(config.approach_angles) + rng.random()) / config.approach_angles
        for angle in angles:
            approach = np.cos(angle) * e1 + np.sin(angle) * e2
            if approach[2] > config.max_approach_up or approach @ view < config.min_view_alignment:
                continue
            prescore = config.weights[0] * quality + config.weights[2] * max(0.0, -approach[2])
            candidates.append((prescore, centre, approach, closing))
    stats["candidates"] = float(len(candidates))
    order = np.argsort([-c[0] for c in candidates], kind="stable")

    found_rows, labels, fallbacks = [], [], []
    for index in order[: config.max_evaluations]:
        _, centre, approach, closing = candidates[index]
        stats["evaluated"] += 1
        result = _check(cloud, tree, centre, approach, closing, config, hand, cos_cone, stats)
        if result is None:
            continue
        row, contacts, failed = result
        if failed:
            fallbacks.append((failed, -row[0], row, contacts))
            continue
        found_rows.append(row)
        labels.append(contacts)
        if len(found_rows) >= config.max_grasps:
            break
    if not found_rows and fallbacks:
        # nothing passed every check: commit to the best guesses, as a learned planner always does
        fallbacks.sort(key=lambda f: (f[0], f[1]))
        found_rows = [f[2] for f in fallbacks[: config.max_grasps]]
        labels = [f[3] for f in fallbacks[: config.max_grasps]]
        stats["fallback"] = 1.0
    if not found_rows:
        return PlanResult(empty_grasps(), time.perf_counter() - started, stats, K)
    grasps = np.stack(found_rows)
    if segmentation is not None:
        for row, contacts in zip(grasps, labels, strict=True):
            ids = segmentation[cloud.pixels[contacts, 0], cloud.pixels[contacts, 1]]
            ids = ids[ids > 0]
            row[16] = np.bincount(ids).argmax() if len(ids) else -1
    grasps = grasps[np.argsort(-grasps[:, 0], kind="stable")]
    camera_from_world = np.linalg.inv(world_from_camera)
    stats["found"] = float(len(grasps))
    grasps = transform_grasps(grasps, camera_from_world)
    return PlanResult(grasps, time.perf_counter() - started, stats, np.asarray(K, dtype=np.float64))


def _support(cosines: np.ndarray) -> float:
    """How well a contact set faces its finger: the mean of the better half of its normals' cosines with the
    closing axis. The pads touch a surface where it faces them squarely, which single-view points only reach at
    the silhouette; the better half stands for that, and averaging it keeps a stray normal from passing."""
    ordered = np.sort(cosines)
    return float(ordered[len(ordered) // 2 :].mean())


def _check(
    cloud, tree, centre, approach, closing, config: PlannerConfig, hand: HandGeometry, cos_cone: float, stats
):
    """The deepest insertion at which a candidate passes every check: ``(world-frame row, contact point indices,
    0)``; with ``config.fallback``, else the one that passes the hard checks (points between the fingers, width,
    table, collisions) and fails the fewest others, ``(row, contacts, that number)``; or None. Counts in ``stats``
    why each depth was rejected (``rejected_<check>``)."""

    def reject(check: str) -> None:
        stats[f"rejected_{check}"] = stats.get(f"rejected_{check}", 0.0) + 1

    near = np.asarray(tree.query_ball_point(centre, hand.reach))
    points = cloud.points[near]
    normals = cloud.contact_normals[near]
    fallback = None  # (row, contacts, failed soft checks) of the best depth that passed the hard checks
    binormal = np.cross(approach, closing)
    rotation = np.column_stack([-binormal, closing, approach])  # the hand frame (grasp_format.hand_pose)
    for depth in config.depths:
        origin = centre + (depth - FINGERTIP_OFFSET) * approach
        local = (points - origin) @ rotation
        between = (
            (np.abs(local[:, 0]) <= hand.pad_half_height)
            & (local[:, 2] >= hand.palm_front)
            & (local[:, 2] <= FINGERTIP_OFFSET)
            & (np.abs(local[:, 1]) <= MAX_WIDTH / 2)
        )
        if between.sum() < config.min_points:
            reject("points")
            continue
        ys = local[between, 1]
        low, high = float(ys.min()), float(ys.max())
        span = high - low
        if span < config.min_span or span > MAX_WIDTH - 2 * config.width_margin:
            reject("width")
            continue
        middle = (low + high) / 2
        origin = origin + middle * closing
        local[:, 1] -= middle
        low, high = low - middle, high - middle
        opening = span + 2 * config.width_margin
        lo = between & (local[:, 1] <= low + config.contact_band)
        hi = between & (local[:, 1] >= high - config.contact_band)
        cos_lo = _support(-(normals[lo] @ rotation[:, 1]))
        cos_hi = _support(normals[hi] @ rotation[:, 1])
        length = min(np.ptp(local[lo, 2]), np.ptp(local[hi, 2]))
        contacts = near[lo | hi]
        risk = float(np.mean(cloud.uncertainty[contacts])) if cloud.uncertainty is not None else 0.0
        soft = [
            check
            for check, failed in (
                ("cone", min(cos_lo, cos_hi) < cos_cone),
                ("contact_length", length < config.min_contact_length),
                (
                    "object_between",
                    cloud.object_share(points[lo].mean(axis=0), points[hi].mean(axis=0))
                    < config.min_object_between,
                ),
                (
                    "uncertainty",
                    config.max_contact_uncertainty is not None and risk > config.max_contact_uncertainty,
                ),
            )
            if failed
        ]
        for check in soft:
            reject(check)
        if soft and (not config.fallback or (fallback is not None and len(soft) >= fallback[2])):
            continue
        if hand_below_table(rotation, origin, opening, hand, config.table_margin):
            reject("table")
            continue
        if hand_collides(local[~between], opening, hand, config.collision_margin, config.collision_points):
            reject("collision")
            continue
        w = config.weights
        score = (
            w[0] * max(0.0, min(cos_lo, cos_hi) - cos_cone) / (1 - cos_cone)
            + w[1] * min(1.0, length / 0.03)
            + w[2] * max(0.0, -approach[2])
            + w[3] * min(1.0, between.sum() / 50)
            - config.uncertainty_weight * risk
            - len(soft)
        )
        grasp_centre = origin + (FINGERTIP_OFFSET - depth) * approach
        rotation_grasp = np.column_stack([approach, closing, binormal])
        row = make_grasps(score, opening, depth, rotation_grasp[None], grasp_centre[None])[0]
        if not soft:
            return row, contacts, 0
        fallback = (row, contacts, len(soft))
    return fallback


class AntipodalPlanner:
    """:func:`plan_grasps` as an object: ``planner(depth, K, world_from_camera, uncertainty, segmentation)``."""

    name = "antipodal"

    def __init__(self, config: PlannerConfig | None = None):
        self.config = config or PlannerConfig()

    def __call__(self, depth, K, world_from_camera, uncertainty=None, segmentation=None) -> PlanResult:
        return plan_grasps(depth, K, world_from_camera, self.config, uncertainty, segmentation)
