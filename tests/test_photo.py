"""The colour-camera model of the generator (transdiff.synth.photo): the camera's marks on a render, drawn per
scene and reproducible."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from transdiff.synth.photo import PhotoConfig, photograph, remove_fireflies, srgb_decode, srgb_encode

#: every mark off but the one a test looks at (JPEG at quality 100 is near-lossless)
PLAIN = PhotoConfig(
    enabled=True,
    exposure_ev=(0.0, 0.0),
    white_balance=0.0,
    vignetting=(0.0, 0.0),
    blur_px=(0.0, 0.0),
    shot_noise=(0.0, 0.0),
    read_noise=(0.0, 0.0),
    jpeg_quality=(100, 100),
)


def test_a_render_through_the_camera_off_is_unchanged_and_plain_is_its_8_bit_copy():
    rgb = np.tile(np.linspace(0.05, 0.95, 16, dtype=np.float32)[None, :, None], (12, 1, 3))
    rgb[..., 1] *= 0.8  # colour: JPEG keeps chroma at half resolution
    assert photograph(rgb, np.random.default_rng(1), PhotoConfig()) is rgb
    plain = photograph(rgb, np.random.default_rng(1), PLAIN)
    assert plain.dtype == np.float32 and plain.shape == rgb.shape
    assert np.abs(plain - rgb).max() < 3 / 255  # 8 bits and JPEG at 100
    np.testing.assert_allclose(srgb_decode(srgb_encode(rgb)), rgb, atol=1e-6)


def test_vignetting_darkens_the_corners_by_the_drawn_strength():
    grey = np.full((61, 81, 3), srgb_encode(np.float32(0.5)), np.float32)
    photo = srgb_decode(photograph(grey, np.random.default_rng(0), replace(PLAIN, vignetting=(0.3, 0.3))))
    assert photo[30, 40].mean() == pytest.approx(0.5, abs=0.01)
    assert photo[0, 0].mean() == pytest.approx(
        0.5 * 0.7, abs=0.01
    )  # 1 - 0.3 (r / r_corner)^2 at r = r_corner


def test_each_scene_draws_its_own_camera_and_the_same_seed_the_same_photo():
    rgb = np.full((24, 32, 3), 0.5, np.float32)
    config = PhotoConfig(enabled=True)
    first, again = (photograph(rgb, np.random.default_rng([7, 2]), config) for _ in range(2))
    other = photograph(rgb, np.random.default_rng([8, 2]), config)
    np.testing.assert_array_equal(first, again)
    assert np.abs(first - other).mean() > 0.005


def test_fireflies_take_their_neighbourhoods_median_and_smooth_images_are_left_alone():
    gradient = np.tile(np.linspace(0.2, 0.6, 32, dtype=np.float32)[None, :, None], (24, 1, 3))
    np.testing.assert_array_equal(remove_fireflies(gradient, 0.06), gradient)
    speckled = gradient.copy()
    speckled[5, 7], speckled[12, 20], speckled[18, 3] = 1.0, 0.0, 0.95  # bright and dark speckle
    cleaned = remove_fireflies(speckled, 0.06)
    np.testing.assert_allclose(cleaned, gradient, atol=0.02)  # each speckle is its neighbours' median again
    assert remove_fireflies(speckled, 0.0) is speckled
