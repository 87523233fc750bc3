"""A CPU antipodal grasp sampler on the point cloud of a (completed) depth image; numpy and scipy only.

1. **Point cloud** (:func:`point_cloud`): the depth back-projected with K and moved to the world frame by the
   camera pose; points above the table (``min_height``) inside the workspace are the objects. The table itself
   (z = 0) is known and checked analytically.
2. **Normals** (:func:`depth_normals`): from the depth image, ``cross(dP/dv, dP/du)`` with one-sided differences
   ``normal_step_px`` apart that take the side with the smaller depth jump (so a silhouette gets the normal of
   its own surface, not of the jump), averaged over 3x3 pixels; they face the camera by construction. A camera
   sees a curved surface only up to short of its grazing edge, so normals at silhouettes lean toward it; for the
   friction-cone tests they may turn up to ``silhouette_tilt_deg`` away from it (:func:`silhouette_normals`).
   On an occluding contour itself (a neighbour farther by more than ``max_depth_jump``) the contact normal is the
   contour's, perpendicular to the line of sight (``contour_normals``, :func:`occluding_contour`): it needs only
   the outline, which a completed glass keeps better than the curvature inside it.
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
   gives one (TransDiff's) and the weight is set (off by default), so that grasps avoid contacts on surfaces the
   method is unsure of.
6. **Fallback** (``fallback``, on by default): when no candidate passes every check, the planner still commits to
   its best guesses, those that pass the hard checks (points between the fingers, width, table, collisions) and
   fail the fewest others, each failed check costing ``fallback_penalty`` of score (so a fallback grasp scores
   below 0 in the logs).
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

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from transdiff.grasp.cloud import PointCloud, point_cloud
from transdiff.grasp.grasp_format import (
    FINGERTIP_OFFSET,
    MAX_WIDTH,
    empty_grasps,
    make_grasps,
    transform_grasps,
)
from transdiff.grasp.hand import HandGeometry, hand_below_table, hand_collides, hand_geometry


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
    #: on an occluding contour (a neighbour farther by more than ``max_depth_jump``) the contact normal is the
    #: contour's: perpendicular to the line of sight, pointing across the contour (``cloud.occluding_contour``);
    #: a completed glass whose depth flattens towards its outline then still shows the sides a hand closes on
    contour_normals: bool = True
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
    #: uncertainty is unaffected. 0 by default: TransDiff's uncertainty ranks its depth errors (AUSE 0.57 of a
    #: random ranking) but not grasp failures (AUROC 0.46 at the contacts, 394 attempts), and at 20 /m it cost
    #: 2.4 points of SR on the 120 grasp scenes (88.3% against 90.7%): its mask doubt lies on the outline, where
    #: antipodal contacts must go
    uncertainty_weight: float = 0.0
    #: reject grasps whose contacts' mean uncertainty exceeds this (m); None: no limit
    max_contact_uncertainty: float | None = None
    #: score weights: friction-cone margin, contact length along the fingers (full at ``full_contact_length``),
    #: approach from above, points between the fingers (full at ``full_points_between``)
    weights: tuple[float, float, float, float] = (0.4, 0.3, 0.2, 0.1)
    full_contact_length: float = 0.03
    full_points_between: int = 50
    #: score a fallback grasp loses per check it fails (so that fallbacks rank below every clean grasp)
    fallback_penalty: float = 1.0
    seed: int = 0


@dataclass
class PlanResult:
    grasps: np.ndarray  # (N, 17) camera frame, best first
    seconds: float
    stats: dict[str, float] = field(default_factory=dict)
    K: np.ndarray | None = None  # the intrinsics of the depth image the grasps were planned on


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
            + w[1] * min(1.0, length / config.full_contact_length)
            + w[2] * max(0.0, -approach[2])
            + w[3] * min(1.0, between.sum() / config.full_points_between)
            - config.uncertainty_weight * risk
            - config.fallback_penalty * len(soft)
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
