"""The depth-sensor models (glass only, and the active stereo camera) and the boundary labels, on scenes whose
answer is known."""

import cv2
import numpy as np
import pytest

from transdiff.data.sample import BACKGROUND, CONTACT, OCCLUSION
from transdiff.synth.labels import boundary_labels
from transdiff.synth.sensor import (
    EDGE_DROPOUT,
    HOLE,
    MATCH_DROPOUT,
    NOISY_SURFACE,
    OBSERVED,
    SEE_THROUGH,
    STEREO_SHADOW,
    SensorConfig,
    depth_edges,
    simulate_depth,
)


def _scene(h=120, w=160):
    """A table at 0.8 m; glass 1 floats in front (0.6 m); glass 2 stands on the table (its depth meets the table's
    along its lower edge); an opaque box (3) at 0.7 m."""
    depth = np.full((h, w), 0.8)
    behind = depth.copy()
    instance = np.zeros((h, w), np.int32)
    instance[20:60, 20:60], depth[20:60, 20:60] = 1, 0.6
    rows = np.arange(30, 90)[:, None]
    instance[30:90, 90:130] = 2
    depth[30:90, 90:130] = 0.8 - 0.002 * (89 - rows)  # touches the table (0.8) at its bottom row
    instance[95:115, 10:40], depth[95:115, 10:40], behind[95:115, 10:40] = 3, 0.7, 0.7
    rgb = np.full((h, w, 3), 0.4)
    rgb[40, 40] = 1.0  # a highlight on glass 1
    return depth, behind, instance, rgb


def test_sensor_fractions_fall_in_their_configured_ranges():
    depth, behind, instance, rgb = _scene()
    config = SensorConfig(hole_fraction=(0.3, 0.5), see_through_fraction=(0.2, 0.3))
    for seed in range(5):
        raw, outcome, fractions = simulate_depth(
            depth, behind, instance, [1, 2], rgb, np.random.default_rng(seed), config
        )
        for instance_id in (1, 2):
            pixels = instance == instance_id
            hole = np.mean(outcome[pixels] == HOLE)
            through = np.mean(outcome[pixels] == SEE_THROUGH)
            assert 0.3 - 1e-3 <= hole <= 0.5 + 1e-3
            assert 0.2 - 1e-3 <= through <= 0.3 + 1e-3
            assert hole == pytest.approx(fractions[instance_id]["hole"], abs=1e-3)
        glass = np.isin(instance, [1, 2])
        assert (raw[outcome == HOLE] == 0).all()
        # see-through pixels return the table behind the glass (to within noise and quantisation)
        through = outcome == SEE_THROUGH
        assert np.abs(raw[through] - behind[through]).max() < 0.006
        surface = outcome == NOISY_SURFACE
        assert surface[glass].any() and np.abs(raw[surface] - depth[surface]).std() > 0.004
        # the silhouette band and the highlight are surface hits
        assert outcome[40, 40] == NOISY_SURFACE
        assert np.mean(outcome[20, 20:60] == NOISY_SURFACE) > 0.8
        # off the glass: depth-dependent noise, quantised to 1 mm, edge dropouts
        observed = outcome == OBSERVED
        assert np.allclose(raw[observed] * 1000, np.round(raw[observed] * 1000), atol=1e-3)
        assert 0.0002 < np.std(raw[observed & (instance == 0)] - 0.8) < 0.005
        assert (outcome == EDGE_DROPOUT).any() and (outcome[instance == 0] != HOLE).all()


def test_sensor_is_deterministic_for_a_seed():
    depth, behind, instance, rgb = _scene()
    first = simulate_depth(depth, behind, instance, [1, 2], rgb, np.random.default_rng(3))[0]
    second = simulate_depth(depth, behind, instance, [1, 2], rgb, np.random.default_rng(3))[0]
    np.testing.assert_array_equal(first, second)


def test_boundary_labels_lie_on_depth_edges_and_contacts():
    depth, _, instance, _ = _scene()
    labels = boundary_labels(depth, instance, [1, 2], jump=0.01, thickness_px=0)
    edges = depth_edges(depth, 0.01)
    assert (labels == OCCLUSION).any() and (labels == CONTACT).any()
    assert edges[labels == OCCLUSION].all()  # every occlusion pixel sits on a depth jump
    # the floating glass has only occlusion boundaries, all around
    assert not (labels[instance == 1] == CONTACT).any()
    assert (labels[20, 20:60] == OCCLUSION).all() and (labels[59, 20:60] == OCCLUSION).all()
    # the standing glass touches the table along its bottom row: a contact edge there, no jump
    assert (labels[89, 91:129] == CONTACT).all()
    assert (labels[30, 90:130] == OCCLUSION).all()
    # nothing is labelled on the opaque box or inside the glasses
    assert (labels[instance == 3] == 0).all() and (labels[30:50, 30:50] == 0).all()
    thick = boundary_labels(depth, instance, [1, 2], jump=0.01, thickness_px=2)
    assert (thick > 0).sum() > 2 * (labels > 0).sum()


def test_a_rim_over_the_glass_own_inside_is_an_occlusion_boundary():
    """On a table at 0.6 m: glass 1's front rim (row 4, 0.50 m, with its front wall below it) hides its inside
    (rows 1-3, 0.55 m); glass 2 is a wall falling 1.5 cm per pixel without a break (steep, not an edge)."""
    depth = np.full((8, 16), 0.6, np.float32)
    instance = np.zeros((8, 16), np.int32)
    instance[1:7, 1:7] = 1
    depth[1:4, 1:7] = 0.55  # the inside
    depth[4:7, 1:7] = 0.50  # the rim and the front wall
    instance[1:7, 9:15] = 2
    depth[1:7, 9:15] = 0.45 + 0.015 * np.arange(6)  # the steep wall, farther to the right
    labels = boundary_labels(depth, instance, [1, 2], jump=0.01, thickness_px=0, self_jump=0.02)
    assert (labels[4, 2:6] == OCCLUSION).all()  # the rim: the inside behind it is 5 cm farther
    assert (labels[3, 2:6] == OCCLUSION).all()  # and the inside's edge behind it: both sides of the jump
    assert (labels[2, 2:6] == BACKGROUND).all()  # the rest of the inside is no edge
    assert (labels[2:5, 10:14] == BACKGROUND).all()  # 1.5 cm steps stay one surface
    without = boundary_labels(depth, instance, [1, 2], jump=0.01, thickness_px=0, self_jump=np.inf)
    assert (without[4, 2:6] == BACKGROUND).all()


def test_a_glass_hidden_in_part_by_another_carries_the_occlusion_label_on_both_outlines():
    """Rendered: a tall glass in front of a second one, seen from the side, so that the front glass hides part of
    the back one. Along every pixel pair where the two glasses meet, both pixels are occlusion boundaries (before
    the lines are widened): the back glass's outline too, or the optimization would join the two surfaces."""
    import trimesh

    from transdiff.synth.render import render
    from transdiff.synth.scene import Camera, GlassMaterial, Light, PlacedObject, Scene, Table, look_at

    def cylinder(radius, height, x, y, instance_id):
        mesh = trimesh.creation.cylinder(radius=radius, height=height, sections=48)
        mesh.apply_translation((0.0, 0.0, height / 2))
        pose = np.eye(4)
        pose[:3, 3] = (x, y, 0.0)
        return PlacedObject(f"glass{instance_id}", mesh, pose, GlassMaterial(ior=1.5), instance_id)

    width, height = 80, 60
    K = np.array([[72.0, 0.0, 39.5], [0.0, 72.0, 29.5], [0.0, 0.0, 1.0]])
    camera = Camera(K, width, height, look_at(np.array([0.45, 0.0, 0.12]), np.array([0.0, 0.0, 0.07])))
    objects = [cylinder(0.03, 0.12, 0.12, 0.035, 1), cylinder(0.04, 0.16, -0.08, 0.0, 2)]
    environment = np.full((16, 32, 3), 0.6, np.float32)
    scene = Scene(
        objects,
        Table(np.full((8, 8, 3), 0.5)),
        camera,
        [Light("area", (0.2, -0.3, 0.9), (8.0,) * 3)],
        environment,
        seed=1,
    )
    rendered = render(scene, spp=4)
    instance = rendered.instance
    labels = boundary_labels(rendered.depth, instance, [1, 2], jump=0.01, thickness_px=0)
    meet = (instance[:, :-1] == 1) & (instance[:, 1:] == 2) | (instance[:, :-1] == 2) & (instance[:, 1:] == 1)
    rows, cols = np.nonzero(meet)
    assert len(rows) >= 10, "the scene must show the two glasses side by side along an edge"
    pair = np.stack([labels[rows, cols], labels[rows, cols + 1]])
    assert (pair == OCCLUSION).all()
    gap = np.abs(rendered.depth[rows, cols] - rendered.depth[rows, cols + 1])
    assert (gap > 0.05).all()  # a real occlusion: the back glass lies about 20 cm behind the front one


def _plane_and_box(h=60, w=120, plane=1.0, box=0.5):
    """A wall at ``plane`` m and a box at ``box`` m in front of it (rows 20-40, columns 60-80); no glass."""
    depth = np.full((h, w), plane)
    depth[20:40, 60:80] = box
    return depth, depth.copy(), np.zeros((h, w), np.int32), np.full((h, w, 3), 0.5)


#: the stereo camera's shadows alone: no matching failures, no edge dropouts
SHADOWS_ONLY = SensorConfig(
    stereo=True, baseline_m=0.05, dropout_fraction=(0.0, 0.0), edge_dropout_probability=0.0
)


def test_the_stereo_shadow_lies_left_of_the_box_and_in_the_frames_left_band_where_the_geometry_puts_it():
    """fx 100 px, baseline 5 cm: the right imager misses fx*B/z = 5 px at the frame's left edge (the wall at 1 m)
    and fx*B*(1/0.5 - 1/1.0) = 5 px of wall beside the box's left side, which the box hides from it."""
    depth, behind, instance, rgb = _plane_and_box()
    raw, outcome, _ = simulate_depth(
        depth, behind, instance, [], rgb, np.random.default_rng(0), SHADOWS_ONLY, fx=100.0
    )
    expected = np.zeros(depth.shape, bool)
    expected[:, :5] = True
    expected[20:40, 55:60] = True
    np.testing.assert_array_equal(outcome == STEREO_SHADOW, expected)
    assert (raw[expected] == 0).all()
    # where there is depth it is the surface's, within the model's noise (std 0.5 mm + 1.5 mm z^2) and 1 mm steps
    seen = raw > 0
    assert seen.sum() == depth.size - expected.sum()
    error = raw[seen] - depth[seen]
    assert np.abs(error).max() < 5 * (0.0005 + 0.0015) + 0.0005
    assert 0.0005 < error[depth[seen] == 1.0].std() < 0.0035
    with pytest.raises(ValueError, match="focal length"):
        simulate_depth(depth, behind, instance, [], rgb, np.random.default_rng(0), SHADOWS_ONLY)


def test_stereo_matching_failures_are_blobs_of_the_drawn_share_and_favour_far_surfaces():
    depth, behind, instance, rgb = _plane_and_box(h=120, w=240)
    depth[:, 120:] -= 0.4  # the right half of the wall at 0.6 m, the left half at 1.0 m
    config = SensorConfig(
        stereo=True, baseline_m=0.0, dropout_fraction=(0.3, 0.3), edge_dropout_probability=0.0
    )
    raw, outcome, _ = simulate_depth(
        depth, depth, instance, [], rgb, np.random.default_rng(1), config, fx=100.0
    )
    failed = outcome == MATCH_DROPOUT
    assert failed.mean() == pytest.approx(0.3, abs=0.01) and (raw[failed] == 0).all()
    count, _, stats, _ = cv2.connectedComponentsWithStats(failed.astype(np.uint8), connectivity=4)
    assert np.median(stats[1:, cv2.CC_STAT_AREA]) >= 8  # blobs, not salt
    assert failed[:, :120].mean() > 1.15 * failed[:, 120:].mean()  # 0.4 m farther: more failures
    # the glass-only model of generator 1.2 is the default and is untouched by the stereo settings
    plain = simulate_depth(depth, depth, instance, [], rgb, np.random.default_rng(1), fx=100.0)[1]
    assert not np.isin(plain, [STEREO_SHADOW, MATCH_DROPOUT]).any()
