"""Procedural glassware: no open mesh set of glass objects can be downloaded here, so glasses are built from 2-D
profiles with real wall thickness, and their proportions are randomised so a model never sees the same glass twice.

A glass is a closed meridian (outer wall up, a rounded rim, the inner wall down, a solid base) swept around +z. The
sweep's cross-section is a rounded square ``{square of half-width q} + {disk of radius w - q}``: q = 0 gives a
surface of revolution, q > 0 the square bottles and jars of ClearGrasp's real sets, from the same profile code.
``w`` is the half-width across the flats, so offsetting the (w, z) profile by the wall thickness gives the inner
wall of both. Meshes follow :mod:`transdiff.synth.scene`: metres, base on z = 0, axis +z, outward winding.

A moving mesh collides in PyBullet as its convex hull, which would fill the cavity of an open glass;
:func:`collision_obj` decomposes a glass into convex parts with V-HACD (``pybullet.vhacd``) once per mesh and
caches the result on disk.

One module, over 400 lines: the profiles, the meshes built from them and their collision parts are one
vocabulary (a shape's parameters), which splitting would scatter across files.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.interpolate import PchipInterpolator
from scipy.spatial import ConvexHull, QhullError

from transdiff.io import write_atomic
from transdiff.synth.scene import GlassMaterial

#: sweep points per quarter turn: 48 sections around a round glass, 52 around a square one
ARC_POINTS = 12
#: pybullet.vhacd settings (its defaults): they keep every open cavity open at 1-6 s per glass (bowls are slowest);
#: coarser or finer voxels barely change the split, and the hulls are refit to the glass afterwards anyway
VHACD_PARAMS: dict[str, float | int] = {
    "resolution": 100_000,
    "depth": 20,
    "concavity": 0.0025,
    "planeDownsampling": 4,
    "convexhullDownsampling": 4,
    "alpha": 0.05,
    "beta": 0.05,
    "gamma": 0.00125,
    "pca": 0,
    "mode": 0,
    "maxNumVerticesPerCH": 64,
    "minVolumePerCH": 0.0001,
    "convexhullApproximation": 1,
}
#: surface samples (with the vertices) that V-HACD's hulls are refit to
FIT_SAMPLES = 20_000


@dataclass(frozen=True)
class Profile:
    """What a shape builder returns: closed meridian loops and where the cavity is.

    Each loop is (n, 3) ``(w, z, q)``: half-width, height and square-core half-width, from the axis to the axis.
    The outer loop runs counter-clockwise in the (w, z) plane (outward normals); a sealed void (a capped bottle's
    inside) is a second loop, clockwise. ``cavity_z`` is the height of the cavity's centre on the axis.
    """

    loops: list[np.ndarray]
    cavity_z: float


@dataclass(frozen=True)
class ShapeSpec:
    """One kind of glassware: its proportion ranges, how to build it, and what it is made of."""

    name: str
    build: Callable[[dict[str, float]], Profile]
    #: uniform ranges of the proportions (metres; ``*_fraction`` and ``taper`` are ratios); canonical = midpoints
    ranges: dict[str, tuple[float, float]]
    #: default optical material (copy it with dataclasses.replace before changing it)
    material: GlassMaterial
    #: what it is made of: "soda-lime glass", "borosilicate glass" or "PET"
    substance: str
    #: every draw has a band of body, neck or stem less than 7.5 cm across: a Panda (8 cm opening) can close on it
    graspable: bool
    #: the cavity opens to the outside (False: sealed, like a capped bottle)
    open: bool = True

    def params(self, rng: np.random.Generator | None = None) -> dict[str, float]:
        """Proportions drawn uniformly from ``ranges``, or the canonical midpoints when ``rng`` is None."""
        if rng is None:
            return {key: (lo + hi) / 2 for key, (lo, hi) in self.ranges.items()}
        return {key: float(rng.uniform(lo, hi)) for key, (lo, hi) in self.ranges.items()}


# --- 2-D profile geometry ------------------------------------------------------------------------------------


def _dedupe(points: np.ndarray, eps: float = 1e-7) -> np.ndarray:
    """Drop consecutive repeated points, which would make zero-length segments and duplicate rings."""
    points = np.asarray(points, dtype=float)
    keep = np.r_[True, np.linalg.norm(np.diff(points, axis=0), axis=1) > eps]
    return points[keep]


def _fillet(corners: list[tuple[float, float]], radii: list[float]) -> np.ndarray:
    """Round the corners of a polyline: corner i becomes a circular arc of radius ``radii[i]`` (0 keeps it sharp),
    about one point per 15 degrees. A radius too big for its segments is shrunk to fit, so any proportions work."""
    pts = np.asarray(corners, dtype=float)
    out = [pts[0]]
    for i in range(1, len(pts) - 1):
        corner, before, after = pts[i], pts[i - 1], pts[i + 1]
        u, v = before - corner, after - corner
        lu, lv = np.linalg.norm(u), np.linalg.norm(v)
        u, v = u / lu, v / lv
        theta = np.arccos(np.clip(u @ v, -1.0, 1.0))  # interior angle
        if radii[i] <= 0 or theta > np.pi - 1e-6:
            out.append(corner)
            continue
        d = min(radii[i] / np.tan(theta / 2), 0.5 * min(lu, lv))
        radius = d * np.tan(theta / 2)
        bisector = (u + v) / np.linalg.norm(u + v)
        centre = corner + bisector * radius / np.sin(theta / 2)
        start, end = corner + u * d - centre, corner + v * d - centre
        a0 = np.arctan2(start[1], start[0])
        sweep = (np.arctan2(end[1], end[0]) - a0 + np.pi) % (2 * np.pi) - np.pi
        angles = a0 + sweep * np.linspace(0, 1, 2 + int(abs(sweep) / np.radians(15)))
        out.extend(centre + radius * np.column_stack((np.cos(angles), np.sin(angles))))
    out.append(pts[-1])
    return _dedupe(np.array(out))


def _offset(curve: np.ndarray, distance: float) -> np.ndarray:
    """Offset a polyline to its left (into the glass, for an outer wall traced upward) by ``distance``, with mitred
    vertices so that the wall keeps its thickness around bends."""
    seg = np.diff(curve, axis=0)
    seg /= np.linalg.norm(seg, axis=1, keepdims=True)
    normal = np.column_stack((-seg[:, 1], seg[:, 0]))
    vertex = np.vstack((normal[:1], normal[:-1] + normal[1:], normal[-1:]))
    vertex /= np.linalg.norm(vertex, axis=1, keepdims=True)
    # a mitre lengthens the offset by 1/cos(half the turn); capped so a sharp corner cannot make a spike
    mitre = np.ones(len(curve))
    mitre[1:-1] = 1 / np.clip(np.sum(vertex[1:-1] * normal[1:], axis=1), 0.5, 1.0)
    return curve + distance * mitre[:, None] * vertex


def _above(curve: np.ndarray, z: float) -> np.ndarray:
    """The end of ``curve`` above height z: from its last upward crossing of z to its end."""
    below = np.flatnonzero(curve[:, 1] < z)
    if len(below) == 0:
        return curve
    i = below[-1]
    a, b = curve[i], curve[i + 1]
    cut = a + (b - a) * (z - a[1]) / (b[1] - a[1])
    return _dedupe(np.vstack((cut, curve[i + 1 :])))


def _below(curve: np.ndarray, z: float) -> np.ndarray:
    """The start of ``curve`` below height z: from its start to its first crossing of z."""
    above = np.flatnonzero(curve[:, 1] > z)
    if len(above) == 0:
        return curve
    i = above[0]
    a, b = curve[i - 1], curve[i]
    cut = a + (b - a) * (z - a[1]) / (b[1] - a[1])
    return _dedupe(np.vstack((curve[:i], cut)))


def _rim(outer_top: np.ndarray, inner_top: np.ndarray, n: int = 5) -> np.ndarray:
    """Interior points of a half-round rim from the outer to the inner top of a wall, bulging upward."""
    chord = inner_top - outer_top
    centre = (outer_top + inner_top) / 2
    # the chord turned clockwise: upward for a rim traced from the outer to the inner wall
    up = np.array([chord[1], -chord[0]]) / np.linalg.norm(chord)
    a = np.linspace(0, np.pi, n)[1:-1, None]
    return centre + np.cos(a) * (outer_top - centre) + np.sin(a) * (np.linalg.norm(chord) / 2) * up


def _lip(outer: np.ndarray, width: float, height: float) -> np.ndarray:
    """Add a rolled lip (a bead ``width`` proud of the wall over its top ``height``), as on beakers and bottles."""
    top = outer[-1, 1]
    wall = _below(outer, top - height)
    u = np.linspace(0, 1, 4)[1:, None]
    bead = wall[-1] + np.hstack((width * np.sin(np.pi / 2 * u), height * u))
    return np.vstack((wall, bead))


def _vessel(
    outer: np.ndarray,
    wall: float,
    floor: float,
    cavity: np.ndarray | None = None,
    lip: tuple[float, float] | None = None,
) -> np.ndarray:
    """The closed (w, z) meridian of an open vessel: ``outer`` (from the axis at z = 0 up to the rim), a rounded
    rim, the inner wall down to the cavity floor at height ``floor``, then the axis.

    The inner wall is ``cavity`` (the outer surface around the cavity, default ``outer``; a stemmed glass passes
    its bowl) offset inward by ``wall``, so the glass is equally thick everywhere but at the base.
    """
    inner = _above(_offset(outer if cavity is None else cavity, wall), floor)
    if not np.isclose(inner[0, 1], floor):
        raise ValueError(f"the floor ({floor:.4f} m) must lie above the offset bottom of the cavity")
    if lip is not None:
        outer = _lip(outer, *lip)
    return np.vstack((outer, _rim(outer[-1], inner[-1]), inner[::-1], [[0.0, floor]]))


def _loop(points: np.ndarray, core: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
    """Attach the square-core half-width q(z) to a (w, z) loop (zero on the axis and for round glasses)."""
    points = _dedupe(points)
    q = np.zeros(len(points)) if core is None else np.where(points[:, 0] > 1e-9, core(points[:, 1]), 0.0)
    return np.column_stack((points, q))


def _square_core(outer: np.ndarray, corner_radius: float) -> Callable[[np.ndarray], np.ndarray]:
    """q(z) of a rounded-square body that narrows into a round neck: the full core up to the shoulder, shrinking
    with the half-width over the shoulder (so the corner radius grows smoothly into the neck's radius), 0 above."""
    body = outer[:, 0].max()
    neck = outer[-1, 0]
    core = body - corner_radius
    shoulder = np.flatnonzero(outer[:, 0] >= body - 1e-9)[-1]
    z = np.r_[0.0, outer[shoulder:, 1]]
    q = core * np.clip(np.r_[1.0, (outer[shoulder:, 0] - neck) / (body - neck)], 0.0, 1.0)
    return lambda heights: np.interp(heights, z, q)


def _smooth_curve(z: np.ndarray, r: np.ndarray, n: int) -> np.ndarray:
    """n points evenly spaced along the shape-preserving (no overshoot) interpolant r(z) through the knots."""
    zz = np.linspace(z[0], z[-1], 400)
    pts = np.column_stack((PchipInterpolator(z, r)(zz), zz))
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    t = np.linspace(0, s[-1], n)
    return np.column_stack((np.interp(t, s, pts[:, 0]), np.interp(t, s, pts[:, 1])))


def _lip_of(p: dict[str, float]) -> tuple[float, float] | None:
    return (p["lip_width"], p["lip_height"]) if "lip_width" in p else None


# --- shape builders ------------------------------------------------------------------------------------------


def _tumbler(p: dict[str, float]) -> Profile:
    """A tapered cup with a flat, thick base: tumbler, shot glass, plastic cup."""
    h, rim = p["height"], p["rim_radius"]
    outer = _fillet([(0, 0), (rim * p["taper"], 0), (rim, h)], [0, p["base_fillet"], 0])
    loop = _vessel(outer, p["wall"], p["floor"], lip=_lip_of(p))
    return Profile([_loop(loop)], cavity_z=(p["floor"] + h) / 2)


def _stemmed(p: dict[str, float]) -> Profile:
    """A bowl on a stem and foot: wine glass, champagne flute. The bowl is half an ellipse up to its widest point
    (at ``widest_fraction`` of its height), then closes in (or not) toward the rim along a quarter cosine."""
    foot_r, foot, stem = p["foot_radius"], p["foot_thickness"], p["stem_radius"]
    z0, height, radius = foot + p["stem_length"], p["bowl_height"], p["bowl_radius"]
    widest, rim = p["widest_fraction"], radius * p["rim_ratio"]
    beta = np.linspace(0, np.pi / 2, 10)
    lower = np.column_stack((radius * np.sin(beta), z0 + height * widest * (1 - np.cos(beta))))
    s = np.linspace(0, 1, 8)[1:]
    upper = np.column_stack(
        (rim + (radius - rim) * np.cos(np.pi / 2 * s), z0 + height * (widest + (1 - widest) * s))
    )
    bowl = np.vstack((lower, upper))
    # a round-edged foot rising into the stem, which flares into the bowl from 3 mm below its bottom
    corners = [(0, 0), (foot_r, 0), (foot_r, foot), (stem, foot + p["foot_rise"]), (stem, z0 - 0.003)]
    base = _fillet(corners, [0, foot / 2, foot / 2, 0.004, 0])
    outer = np.vstack((base, bowl[bowl[:, 0] > 2 * stem]))
    loop = _vessel(outer, p["wall"], z0 + p["bowl_floor"], cavity=bowl)
    return Profile([_loop(loop)], cavity_z=z0 + height * widest)


def _necked(p: dict[str, float]) -> Profile:
    """A body, a shoulder and a neck: bottle, jar; with ``corner_radius`` the body is a rounded
    square (square bottle, square jar) that turns round over the shoulder."""
    h, body, neck = p["height"], p["body_radius"], p["neck_radius"]
    z_neck = h - p["neck_height"]
    z_body = z_neck - p["shoulder_height"]
    outer = _fillet(
        [(0, 0), (body, 0), (body, z_body), (neck, z_neck), (neck, h)],
        [0, p["base_fillet"], p["shoulder_fillet"], p["neck_fillet"], 0],
    )
    core = _square_core(outer, p["corner_radius"]) if "corner_radius" in p else None
    loop = _vessel(outer, p["wall"], p["floor"], lip=_lip_of(p))
    return Profile([_loop(loop, core)], cavity_z=(p["floor"] + z_body) / 2)


def _flask(p: dict[str, float]) -> Profile:
    """An Erlenmeyer flask: a straight cone from a rounded base edge into a cylindrical neck with a lip."""
    base, neck, cone = p["base_radius"], p["neck_radius"], p["cone_height"]
    outer = _fillet(
        [(0, 0), (base, 0), (neck, cone), (neck, cone + p["neck_height"])],
        [0, p["base_fillet"], p["neck_fillet"], 0],
    )
    loop = _vessel(outer, p["wall"], p["floor"], lip=_lip_of(p))
    return Profile([_loop(loop)], cavity_z=(p["floor"] + cone) / 2)


def _bowl(p: dict[str, float]) -> Profile:
    """A bowl: a flat base and a quarter-elliptic wall, vertical at the rim."""
    rim, h = p["rim_radius"], p["height"]
    base = rim * p["base_fraction"]
    beta = np.linspace(0, np.pi / 2, 13)
    wall = np.column_stack((base + (rim - base) * np.sin(beta), h * (1 - np.cos(beta))))
    outer = np.vstack(([[0.0, 0.0]], wall))
    return Profile([_loop(_vessel(outer, p["wall"], p["floor"]))], cavity_z=(p["floor"] + h) / 2)


def _bulb(p: dict[str, float]) -> Profile:
    """A smooth body through base, belly, (neck) and rim radii: vase, carafe, stemless glass."""
    h = p["height"]
    knots = [(0.0, p["base_radius"]), (p["belly_fraction"] * h, p["belly_radius"])]
    if "neck_radius" in p:
        knots.append((p["neck_fraction"] * h, p["neck_radius"]))
    knots.append((h, p["rim_radius"]))
    z, r = np.array(knots).T
    curve = _smooth_curve(z, r, 22)
    outer = _fillet(np.vstack(([[0.0, 0.0]], curve)), [0, p["base_fillet"]] + [0] * (len(curve) - 1))
    return Profile([_loop(_vessel(outer, p["wall"], p["floor"]))], cavity_z=(p["floor"] + h) / 2)


def _capped(p: dict[str, float]) -> Profile:
    """A thin plastic bottle sealed by a screw cap: a solid shell around a closed void."""
    h, body, neck, cap = p["height"], p["body_radius"], p["neck_radius"], p["cap_height"]
    z_cap = h - cap
    z_neck = z_cap - p["neck_height"]
    z_body = p["body_fraction"] * h
    corners = [(0, 0), (body, 0), (body, z_body), (neck, z_neck)]
    fillets = [0, p["base_fillet"], p["shoulder_fillet"], p["neck_fillet"]]
    cap_r = neck + p["cap_overhang"]
    # the cap: a short cylinder over the neck, its top edge rounded by 1.5 mm
    outer = _fillet(
        corners + [(neck, z_cap), (cap_r, z_cap), (cap_r, h), (0, h)], fillets + [0, 0, 0.0015, 0]
    )
    inner = _offset(_fillet(corners + [(neck, h)], fillets + [0]), p["wall"])
    inner = _below(_above(inner, p["floor"]), h - p["cap_top"])
    void = np.vstack(([[0.0, p["floor"]]], inner, [[0.0, inner[-1, 1]]]))
    return Profile([_loop(outer), _loop(void[::-1])], cavity_z=(p["floor"] + z_body) / 2)


# --- the registry --------------------------------------------------------------------------------------------


# refractive indices: soda-lime (table) glass 1.52, borosilicate (lab) glass 1.47, PET (bottles, cups) 1.575;
# a fresh instance per shape, since GlassMaterial is mutable
def _soda_lime() -> GlassMaterial:
    return GlassMaterial(ior=1.52)


def _borosilicate() -> GlassMaterial:
    return GlassMaterial(ior=1.47)


def _pet() -> GlassMaterial:
    return GlassMaterial(ior=1.575)


_GLASS_WALL = (0.002, 0.0035)  # tableware glass
_PLASTIC_WALL = (0.0008, 0.0012)  # PET bottles and cups
_LAB_WALL = (0.0015, 0.0025)  # beakers and flasks


def _spec(
    name: str,
    build: Callable[[dict[str, float]], Profile],
    material: GlassMaterial,
    substance: str,
    graspable: bool = True,
    is_open: bool = True,
    **ranges: tuple[float, float],
) -> ShapeSpec:
    """A ShapeSpec with its ranges as keywords, so that the registry below reads as a table."""
    return ShapeSpec(name, build, ranges, material, substance, graspable, is_open)


# fmt: off
SHAPES: dict[str, ShapeSpec] = {
    spec.name: spec
    for spec in (
        _spec(
            "tumbler", _tumbler, _soda_lime(), "soda-lime glass",
            height=(0.085, 0.14), rim_radius=(0.03, 0.038), taper=(0.78, 0.95), base_fillet=(0.003, 0.006),
            wall=_GLASS_WALL, floor=(0.006, 0.012),
        ),
        _spec(
            "wine_glass", _stemmed, _soda_lime(), "soda-lime glass",
            foot_radius=(0.03, 0.038), foot_thickness=(0.003, 0.005), foot_rise=(0.003, 0.008),
            stem_radius=(0.0035, 0.005), stem_length=(0.05, 0.08), bowl_radius=(0.036, 0.044),
            bowl_height=(0.08, 0.1), widest_fraction=(0.35, 0.5), rim_ratio=(0.75, 0.9), wall=(0.0018, 0.003),
            bowl_floor=(0.004, 0.008),
        ),
        _spec(
            "bottle", _necked, _soda_lime(), "soda-lime glass",
            height=(0.18, 0.245), body_radius=(0.028, 0.037), neck_radius=(0.011, 0.015),
            shoulder_height=(0.03, 0.05), neck_height=(0.04, 0.07), base_fillet=(0.004, 0.008),
            shoulder_fillet=(0.015, 0.03), neck_fillet=(0.008, 0.02), wall=(0.0025, 0.0035), floor=(0.005, 0.01),
            lip_width=(0.0015, 0.0025), lip_height=(0.006, 0.012),
        ),
        _spec(
            "water_bottle", _capped, _pet(), "PET", is_open=False,
            height=(0.17, 0.23), body_radius=(0.03, 0.036), neck_radius=(0.0125, 0.0145),
            body_fraction=(0.55, 0.68), neck_height=(0.008, 0.015), cap_height=(0.012, 0.018),
            cap_overhang=(0.0015, 0.0025), cap_top=(0.0015, 0.0025), base_fillet=(0.005, 0.01),
            shoulder_fillet=(0.02, 0.035), neck_fillet=(0.005, 0.01), wall=_PLASTIC_WALL, floor=(0.0015, 0.0025),
        ),
        _spec(
            "jar", _necked, _soda_lime(), "soda-lime glass",
            height=(0.08, 0.14), body_radius=(0.032, 0.038), neck_radius=(0.022, 0.028),
            shoulder_height=(0.006, 0.012), neck_height=(0.008, 0.014), base_fillet=(0.005, 0.009),
            shoulder_fillet=(0.005, 0.01), neck_fillet=(0.002, 0.004), wall=(0.0025, 0.004), floor=(0.005, 0.009),
            lip_width=(0.001, 0.002), lip_height=(0.003, 0.005),
        ),
        _spec(
            "bowl", _bowl, _soda_lime(), "soda-lime glass", graspable=False,
            rim_radius=(0.055, 0.075), height=(0.05, 0.075), base_fraction=(0.4, 0.55), wall=(0.003, 0.004),
            floor=(0.0045, 0.007),
        ),
        _spec(
            "beaker", _tumbler, _borosilicate(), "borosilicate glass",
            height=(0.07, 0.13), rim_radius=(0.025, 0.037), taper=(1.0, 1.0), base_fillet=(0.002, 0.004),
            wall=_LAB_WALL, floor=(0.0028, 0.004), lip_width=(0.0015, 0.0025), lip_height=(0.003, 0.005),
        ),
        _spec(
            "square_bottle", _necked, _pet(), "PET",
            height=(0.15, 0.22), body_radius=(0.026, 0.034), corner_radius=(0.006, 0.011),
            neck_radius=(0.011, 0.014), shoulder_height=(0.025, 0.045), neck_height=(0.015, 0.025),
            base_fillet=(0.003, 0.005), shoulder_fillet=(0.008, 0.015), neck_fillet=(0.004, 0.008),
            wall=_PLASTIC_WALL, floor=(0.0015, 0.0025), lip_width=(0.0015, 0.0025), lip_height=(0.003, 0.005),
        ),
        _spec(
            "champagne_flute", _stemmed, _soda_lime(), "soda-lime glass",
            foot_radius=(0.028, 0.034), foot_thickness=(0.003, 0.004), foot_rise=(0.003, 0.006),
            stem_radius=(0.003, 0.0045), stem_length=(0.04, 0.07), bowl_radius=(0.023, 0.029),
            bowl_height=(0.12, 0.15), widest_fraction=(0.5, 0.7), rim_ratio=(0.85, 1.0), wall=(0.0018, 0.0028),
            bowl_floor=(0.004, 0.008),
        ),
        _spec(
            "shot_glass", _tumbler, _soda_lime(), "soda-lime glass",
            height=(0.05, 0.07), rim_radius=(0.021, 0.026), taper=(0.72, 0.88), base_fillet=(0.002, 0.004),
            wall=(0.0025, 0.004), floor=(0.01, 0.02),
        ),
        _spec(
            "stemless_glass", _bulb, _soda_lime(), "soda-lime glass",
            height=(0.085, 0.12), base_radius=(0.024, 0.03), belly_radius=(0.036, 0.042),
            belly_fraction=(0.3, 0.45), rim_radius=(0.027, 0.034), base_fillet=(0.004, 0.007), wall=_GLASS_WALL,
            floor=(0.005, 0.01),
        ),
        _spec(
            "erlenmeyer_flask", _flask, _borosilicate(), "borosilicate glass",
            base_radius=(0.03, 0.042), cone_height=(0.06, 0.095), neck_radius=(0.01, 0.014),
            neck_height=(0.02, 0.035), base_fillet=(0.006, 0.01), neck_fillet=(0.006, 0.012), wall=_LAB_WALL,
            floor=(0.0028, 0.004), lip_width=(0.0015, 0.0025), lip_height=(0.003, 0.005),
        ),
        _spec(
            "vase", _bulb, _soda_lime(), "soda-lime glass",
            height=(0.15, 0.245), base_radius=(0.028, 0.038), belly_radius=(0.042, 0.055),
            belly_fraction=(0.25, 0.4), neck_radius=(0.016, 0.024), neck_fraction=(0.72, 0.85),
            rim_radius=(0.022, 0.034), base_fillet=(0.004, 0.008), wall=(0.0025, 0.004), floor=(0.008, 0.015),
        ),
        _spec(
            "carafe", _bulb, _soda_lime(), "soda-lime glass",
            height=(0.18, 0.245), base_radius=(0.04, 0.048), belly_radius=(0.046, 0.055),
            belly_fraction=(0.1, 0.2), neck_radius=(0.017, 0.022), neck_fraction=(0.6, 0.72),
            rim_radius=(0.021, 0.028), base_fillet=(0.006, 0.01), wall=(0.0025, 0.0035), floor=(0.006, 0.01),
        ),
        _spec(
            "plastic_cup", _tumbler, _pet(), "PET",
            height=(0.08, 0.12), rim_radius=(0.036, 0.045), taper=(0.6, 0.75), base_fillet=(0.003, 0.005),
            wall=_PLASTIC_WALL, floor=(0.0013, 0.002), lip_width=(0.0015, 0.0025), lip_height=(0.002, 0.0035),
        ),
        _spec(
            "square_jar", _necked, _soda_lime(), "soda-lime glass",
            height=(0.07, 0.12), body_radius=(0.028, 0.037), corner_radius=(0.008, 0.014),
            neck_radius=(0.02, 0.026), shoulder_height=(0.008, 0.015), neck_height=(0.008, 0.014),
            base_fillet=(0.003, 0.006), shoulder_fillet=(0.004, 0.008), neck_fillet=(0.002, 0.004),
            wall=(0.003, 0.004), floor=(0.006, 0.01), lip_width=(0.001, 0.002), lip_height=(0.003, 0.005),
        ),
    )
}

#: shapes for training and the grasp benchmark; fixed so that results stay comparable
KNOWN_SHAPES: tuple[str, ...] = (
    "tumbler", "wine_glass", "bottle", "water_bottle", "jar", "bowl", "beaker", "square_bottle",
)
# fmt: on
#: shapes never seen in training: the novel-object split
NOVEL_SHAPES: tuple[str, ...] = tuple(name for name in SHAPES if name not in KNOWN_SHAPES)


# --- meshes --------------------------------------------------------------------------------------------------


def _sweep(loop: np.ndarray) -> trimesh.Trimesh:
    """Sweep a (w, z, q) loop around +z: each point becomes the ring ``square(q) + disk(w - q)`` at height z."""
    w, z, q = loop.T
    r = np.maximum(w - q, 0.0)
    quarter = np.linspace(0, np.pi / 2, ARC_POINTS + 1)
    angle = (np.arange(4)[:, None] * np.pi / 2 + quarter).ravel()
    sign = np.repeat([[1, 1], [-1, 1], [-1, -1], [1, -1]], ARC_POINTS + 1, axis=0)
    xy = q[:, None, None] * sign + r[:, None, None] * np.column_stack((np.cos(angle), np.sin(angle)))
    n, m = xy.shape[:2]
    vertices = np.concatenate((xy, np.broadcast_to(z[:, None, None], (n, m, 1))), axis=2).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(m), indexing="ij")
    a, b = i * m + j, i * m + (j + 1) % m
    c, d = a + m, b + m
    faces = np.concatenate((np.stack((a, b, c), -1), np.stack((c, b, d), -1))).reshape(-1, 3)
    # coincident ring points (on the axis, or where q = 0 and the square's edges vanish) merge; the triangles
    # between them collapse and are dropped, which leaves fans and a closed surface
    mesh = trimesh.Trimesh(vertices, faces, process=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    return mesh


def make_glass(name: str, rng: np.random.Generator | None = None) -> trimesh.Trimesh:
    """A watertight glass of kind ``name`` (a key of SHAPES) with proportions drawn by ``rng`` (None: canonical).

    ``mesh.metadata["glassware"]`` records the shape, its proportions and the cavity centre (object frame)."""
    if name not in SHAPES:
        raise KeyError(f"unknown glassware shape {name!r}; known: {', '.join(SHAPES)}")
    spec = SHAPES[name]
    params = spec.params(rng)
    profile = spec.build(params)
    mesh = trimesh.util.concatenate([_sweep(loop) for loop in profile.loops])
    mesh.metadata["glassware"] = {
        "shape": name,
        "params": params,
        "cavity_center": (0.0, 0.0, profile.cavity_z),
    }
    return mesh


# --- convex decomposition ------------------------------------------------------------------------------------


def _mesh_key(mesh: trimesh.Trimesh) -> str:
    """Content hash of a mesh and the decomposition settings: the same (randomised) glass is decomposed once."""
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(mesh.vertices, dtype="<f8").tobytes())
    digest.update(np.ascontiguousarray(mesh.faces, dtype="<i8").tobytes())
    digest.update(repr((sorted(VHACD_PARAMS.items()), FIT_SAMPLES)).encode())
    return digest.hexdigest()[:32]


def _write_obj(meshes: list[trimesh.Trimesh], path: Path) -> None:
    """Wavefront OBJ with one object per mesh (``o`` groups: PyBullet makes a convex hull of each)."""
    trimesh.Scene(meshes).export(path, file_type="obj", include_normals=False, include_texture=False)


def _read_obj(path: Path) -> list[trimesh.Trimesh]:
    """The objects of an OBJ file of disjoint parts (V-HACD's, :func:`_write_obj`'s) as separate meshes."""
    return list(trimesh.load(path, force="mesh", process=False).split(only_watertight=False))


def _farthest_points(points: np.ndarray, count: int) -> np.ndarray:
    """``count`` of ``points`` spread as far apart as possible (all of them if there are no more)."""
    if len(points) <= count:
        return points
    chosen = [int(np.argmax(np.linalg.norm(points - points.mean(0), axis=1)))]
    distance = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(count - 1):
        chosen.append(int(np.argmax(distance)))
        distance = np.minimum(distance, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return points[chosen]


def _fit_hulls(mesh: trimesh.Trimesh, parts: list[trimesh.Trimesh]) -> list[trimesh.Trimesh]:
    """Shrink V-HACD's hulls onto the glass. V-HACD builds them from voxel corners, which stand up to ~1.7 voxels
    (2-3 mm here) proud of the surface, so a glass would rest on air and touch its neighbours early. Each hull is
    replaced by the hull of the glass's vertices and surface samples inside it (at most maxNumVerticesPerCH
    points); the hulls overlap, so they still cover the glass, to within ~1 mm."""
    samples, _ = trimesh.sample.sample_surface(mesh, FIT_SAMPLES, seed=0)
    points = np.vstack((mesh.vertices, samples))
    fitted = []
    for part in parts:
        planes = ConvexHull(part.vertices).equations
        inside = points[np.all(points @ planes[:, :3].T + planes[:, 3] <= 1e-9, axis=1)]
        try:
            hull = ConvexHull(inside)
        except (QhullError, ValueError):  # a sliver holding too few points to span a volume: keep V-HACD's
            fitted.append(part)
            continue
        kept = _farthest_points(inside[hull.vertices], int(VHACD_PARAMS["maxNumVerticesPerCH"]))
        fitted.append(trimesh.convex.convex_hull(kept))
    return fitted


@contextlib.contextmanager
def _stdout_to_devnull() -> Iterator[None]:
    """Silence C-level stdout (V-HACD prints its usage text and progress there), for the whole process."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(devnull)
        os.close(saved)


def collision_obj(mesh: trimesh.Trimesh, cache_dir: Path) -> Path:
    """An OBJ of the mesh's convex parts (one OBJ object each), for PyBullet's
    ``createCollisionShape(GEOM_MESH, fileName=...)``, which makes one convex hull per object.

    Decomposed with V-HACD once per mesh content and cached in ``cache_dir``; the file appears atomically
    (written under a temporary name, then renamed), so an interrupted run leaves no half file and parallel
    workers may share the cache."""
    import pybullet  # here, not at the top: pybullet prints a banner on import and only V-HACD needs it

    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    target = cache_dir / f"vhacd-{_mesh_key(mesh)}.obj"
    if target.exists():
        return target
    with tempfile.TemporaryDirectory(prefix="vhacd-") as work:
        source, result = Path(work) / "in.obj", Path(work) / "out.obj"
        _write_obj([mesh], source)
        with _stdout_to_devnull():
            pybullet.vhacd(str(source), str(result), str(Path(work) / "log.txt"), **VHACD_PARAMS)
        if not result.exists() or result.stat().st_size == 0:
            raise RuntimeError(f"V-HACD wrote no decomposition for a mesh of {len(mesh.faces)} faces")
        parts = _fit_hulls(mesh, _read_obj(result))
    return write_atomic(target, lambda tmp: _write_obj(parts, tmp))


def convex_parts(mesh: trimesh.Trimesh, cache_dir: Path) -> list[trimesh.Trimesh]:
    """The convex pieces of ``mesh`` for collision (cached, see :func:`collision_obj`), in the mesh's frame."""
    return _read_obj(collision_obj(mesh, cache_dir))
