"""Procedural glassware: every shape is a valid, realistic solid with real walls; the known/novel split is fixed;
the V-HACD decomposition keeps a cup open, fits the glass and is cached atomically."""

from __future__ import annotations

import time

import numpy as np
import pytest
from matplotlib.path import Path as PolygonPath
from scipy.spatial import ConvexHull
from trimesh.intersections import mesh_plane

from transdiff.synth import glassware
from transdiff.synth.glassware import (
    KNOWN_SHAPES,
    NOVEL_SHAPES,
    SHAPES,
    collision_obj,
    convex_parts,
    make_glass,
)

DRAWS = (None, 1, 2, 3)  # the canonical glass and three random ones


def draw(name: str, seed: int | None):
    """A glass and the proportions it was drawn with."""
    mesh = make_glass(name, None if seed is None else np.random.default_rng(seed))
    return mesh, mesh.metadata["glassware"]["params"]


def ray_hits(mesh, origin, direction) -> np.ndarray:
    """Distances along a ray to the surfaces it crosses (Moller-Trumbore: trimesh's ray casting needs rtree)."""
    tri = mesh.triangles
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, p)
    inv = 1 / np.where(np.abs(det) > 1e-15, det, np.inf)
    s = origin - tri[:, 0]
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = q @ direction * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
    return np.unique(np.round(t[hit], 9))  # a ray through an edge meets two triangles: one surface


def proper_crossings(loop: np.ndarray) -> int:
    """How many pairs of non-adjacent edges of a closed polygon cross each other."""
    a = loop
    b = np.roll(loop, -1, axis=0)
    i, j = np.triu_indices(len(a), 2)
    keep = ~((i == 0) & (j == len(a) - 1))
    i, j = i[keep], j[keep]

    def side(p, q, r):
        return np.sign((q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0]))

    cross = (side(a[i], b[i], a[j]) * side(a[i], b[i], b[j]) < 0) & (
        side(a[j], b[j], a[i]) * side(a[j], b[j], b[i]) < 0
    )
    return int(cross.sum())


def distance_to_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Distance from each point to the boundary of a closed polygon."""
    a, b = polygon, np.roll(polygon, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("pij,ij->pi", points[:, None] - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    return np.linalg.norm(points[:, None] - (a + t[..., None] * ab), axis=2).min(axis=1)


def test_registry_and_split_are_fixed():
    assert len(SHAPES) >= 12
    assert KNOWN_SHAPES == (
        "tumbler", "wine_glass", "bottle", "water_bottle", "jar", "bowl", "beaker", "square_bottle",
    )  # fmt: skip
    assert NOVEL_SHAPES == (
        "champagne_flute", "shot_glass", "stemless_glass", "erlenmeyer_flask", "vase", "carafe", "plastic_cup",
        "square_jar",
    )  # fmt: skip
    assert not set(KNOWN_SHAPES) & set(NOVEL_SHAPES)
    assert set(KNOWN_SHAPES) | set(NOVEL_SHAPES) == set(SHAPES)
    square = {name for name, spec in SHAPES.items() if "corner_radius" in spec.ranges}
    assert square & set(KNOWN_SHAPES) and square & set(NOVEL_SHAPES)  # non-round shapes on both sides
    assert sum(spec.graspable for spec in SHAPES.values()) >= len(SHAPES) - 2
    with pytest.raises(KeyError, match="unknown glassware"):
        make_glass("teapot")


def test_materials():
    for spec in SHAPES.values():
        low, high = (1.45, 1.55) if "glass" in spec.substance else (1.49, 1.59)
        assert low <= spec.material.ior <= high, spec.name
        assert spec.material.roughness == 0 and spec.material.tint == (1.0, 1.0, 1.0)
    assert len({id(spec.material) for spec in SHAPES.values()}) == len(SHAPES)  # no shared mutable default


@pytest.mark.parametrize("name", list(SHAPES))
def test_every_draw_is_a_valid_realistic_solid(name):
    spec = SHAPES[name]
    for seed in DRAWS:
        mesh, params = draw(name, seed)
        what = f"{name} draw {seed}"
        assert mesh.is_watertight and mesh.is_winding_consistent, what
        assert mesh.volume > 0, what  # outward normals
        assert abs(mesh.bounds[0, 2]) < 1e-6, what  # base on z = 0
        assert np.allclose(mesh.bounds[:, :2].sum(axis=0), 0, atol=1e-6), what  # axis along +z
        assert len(mesh.faces) < 6000, what
        assert 0.05 <= mesh.extents[2] <= 0.25, what
        assert 0.02 <= np.linalg.norm(mesh.vertices[:, :2], axis=1).max() <= 0.1, what
        assert all(lo <= params[key] <= hi for key, (lo, hi) in spec.ranges.items())

        profile = spec.build(params)
        outer = profile.loops[0]
        for loop in profile.loops:
            assert proper_crossings(loop[:, :2]) == 0, what  # the meridian does not fold over itself
            assert np.all(loop[:, 0] - loop[:, 2] >= -1e-12), what  # corner radius w - q never negative
        for void in profile.loops[1:]:  # off the axis, a sealed void lies inside the outer surface
            off_axis = void[void[:, 0] > 0, :2]
            assert PolygonPath(outer[:, :2]).contains_points(off_axis).all(), what

        if spec.graspable:  # a 1 cm band somewhere narrower than 7.5 cm, for a Panda's 8 cm opening
            top = mesh.bounds[1, 2]
            widths = []
            for z in np.arange(0.01, top - 0.005, 0.0025):
                section = mesh_plane(mesh, [0, 0, 1], [0, 0, z])
                widths.append(2 * np.abs(section[..., :2]).max())
            band = np.convolve(np.array(widths) < 0.075, np.ones(5), mode="valid")
            assert band.max() == 5, what


@pytest.mark.parametrize("name", list(SHAPES))
def test_walls_are_real(name):
    """Sideways from the cavity centre a ray meets the inner then the outer wall, one wall thickness apart (more
    where the wall slopes); straight up it leaves through the mouth, unless the bottle is capped."""
    spec = SHAPES[name]
    for seed in DRAWS:
        mesh, params = draw(name, seed)
        centre = np.array(mesh.metadata["glassware"]["cavity_center"])
        sideways = ray_hits(mesh, centre, np.array([np.cos(0.1), np.sin(0.1), 0.0]))
        assert len(sideways) >= 2 and len(sideways) % 2 == 0, f"{name} draw {seed}"
        thickness = sideways[1] - sideways[0]
        assert 0.95 * params["wall"] <= thickness <= 1.6 * params["wall"], f"{name} draw {seed}: {thickness}"
        assert 0.0007 <= thickness <= 0.006
        up = ray_hits(mesh, centre, np.array([0.0, 0.0, 1.0]))
        assert (len(up) == 0) == spec.open, f"{name} draw {seed}"


def test_draws_are_deterministic():
    for name in ("wine_glass", "square_bottle"):
        a, b = make_glass(name, np.random.default_rng(5)), make_glass(name, np.random.default_rng(5))
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
        assert a.metadata["glassware"]["params"] == b.metadata["glassware"]["params"]
        c = make_glass(name, np.random.default_rng(6))
        assert not np.array_equal(a.vertices, c.vertices)
        canonical = make_glass(name)
        assert np.array_equal(canonical.vertices, make_glass(name).vertices)
        expected = {key: (lo + hi) / 2 for key, (lo, hi) in SHAPES[name].ranges.items()}
        assert canonical.metadata["glassware"] == {
            "shape": name,
            "params": expected,
            "cavity_center": canonical.metadata["glassware"]["cavity_center"],
        }


@pytest.fixture(scope="module")
def decomposed(tmp_path_factory):
    """The canonical tumbler decomposed once: (mesh, cache dir, parts, seconds it took)."""
    cache = tmp_path_factory.mktemp("vhacd")
    mesh = make_glass("tumbler")
    start = time.perf_counter()
    parts = convex_parts(mesh, cache)
    return mesh, cache, parts, time.perf_counter() - start


def test_convex_parts_keep_the_cup_open_and_fit_it(decomposed):
    mesh, _, parts, seconds = decomposed
    assert 3 <= len(parts) <= 64 and seconds < 20
    centre = np.array(mesh.metadata["glassware"]["cavity_center"])
    hulls = [ConvexHull(part.vertices) for part in parts]
    for part, hull in zip(parts, hulls, strict=True):
        assert part.is_watertight and len(part.vertices) <= glassware.VHACD_PARAMS["maxNumVerticesPerCH"]
        assert np.max(hull.equations[:, :3] @ centre + hull.equations[:, 3]) > 0.01  # cavity centre: outside

    # tight: no hull pokes more than 0.5 mm out of the glass (V-HACD's own stand 2-3 mm proud) ...
    meridian = SHAPES["tumbler"].build(SHAPES["tumbler"].params()).loops[0][:, :2]
    points = np.vstack([part.vertices for part in parts])
    rz = np.column_stack((np.linalg.norm(points[:, :2], axis=1), points[:, 2]))
    outside = rz[~PolygonPath(meridian).contains_points(rz)]
    assert distance_to_polygon(outside, meridian).max(initial=0) < 0.0005
    assert points[:, 2].min() > -1e-6
    # ... and together they cover the glass
    samples = mesh.sample(5000, seed=1)
    gap = np.min([np.max(samples @ h.equations[:, :3].T + h.equations[:, 3], axis=1) for h in hulls], axis=0)
    assert np.mean(gap < 0.001) > 0.98


def test_decomposition_is_cached(decomposed):
    mesh, cache, parts, seconds = decomposed
    (cached,) = cache.iterdir()
    assert cached.suffix == ".obj"
    stamp = cached.stat().st_mtime_ns
    start = time.perf_counter()
    again = convex_parts(mesh, cache)
    assert time.perf_counter() - start < min(0.5, seconds / 3)
    assert cached.stat().st_mtime_ns == stamp and collision_obj(mesh, cache) == cached
    assert [p.vertices.tolist() for p in again] == [p.vertices.tolist() for p in parts]


def test_interrupted_decomposition_leaves_no_file(tmp_path, monkeypatch):
    mesh = make_glass("shot_glass", np.random.default_rng(0))

    def interrupted(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(glassware.os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        collision_obj(mesh, tmp_path)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    path = collision_obj(mesh, tmp_path)
    assert list(tmp_path.iterdir()) == [path]


def test_pybullet_sees_the_parts_and_a_ball_drops_into_the_cup(decomposed):
    import pybullet as pb

    mesh, cache, parts, _ = decomposed
    client = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0, 0, -9.81, physicsClientId=client)
        pb.createMultiBody(
            0, pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=client), physicsClientId=client
        )
        shape = pb.createCollisionShape(
            pb.GEOM_MESH, fileName=str(collision_obj(mesh, cache)), physicsClientId=client
        )
        cup = pb.createMultiBody(0.2, shape, basePosition=[0, 0, 0.002], physicsClientId=client)
        assert len(pb.getCollisionShapeData(cup, -1, physicsClientId=client)) == len(parts)
        ball_shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=0.01, physicsClientId=client)
        ball = pb.createMultiBody(0.01, ball_shape, basePosition=[0, 0, 0.15], physicsClientId=client)
        for _ in range(480):
            pb.stepSimulation(physicsClientId=client)
        cup_z = pb.getBasePositionAndOrientation(cup, physicsClientId=client)[0][2]
        ball_xyz = np.array(pb.getBasePositionAndOrientation(ball, physicsClientId=client)[0])
    finally:
        pb.disconnect(client)
    floor = SHAPES["tumbler"].params()["floor"]
    assert abs(cup_z) < 0.002  # upright on its base (PyBullet's contact margin keeps ~1 mm of air)
    assert np.linalg.norm(ball_xyz[:2]) < 0.03 and ball_xyz[2] < floor + 0.01 + 0.003  # on the cup's floor
