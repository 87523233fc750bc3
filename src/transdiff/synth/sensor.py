"""A depth-sensor model for glass: what an active stereo / time-of-flight camera returns on transparent objects.

On glass pixels each object gets a random mix of three failures, in spatially coherent patches as real sensors
show them: holes (no depth), the depth of the surface behind the glass (the sensor sees through it), and hits on
the glass surface that are noisy (more likely near the silhouette and on specular highlights, where real sensors
do get a return). Everywhere: depth-dependent Gaussian noise, quantisation, dropouts on depth edges, a range limit.

With ``stereo`` on, the failures of an active stereo camera such as a RealSense D435 (whose depth is seen from its
left imager) come on top, everywhere in the frame and not only on glass, as the real fixture frame shows them
(27% of its off-glass pixels have no depth):

- the second imager's shadow: a point the right imager (``baseline_m`` to the right) cannot see has no disparity,
  so a band beside the left edge of every nearer surface, ``fx * baseline * (1/z_near - 1/z_far)`` pixels wide,
  and the frame's left band of ``fx * baseline / z`` pixels are holes;
- matching failures on surfaces without texture or return (white cloth, dark or far surfaces): holes in blobs of
  ``dropout_sigma_px``, covering a share of the frame drawn from ``dropout_fraction``, more of them far away.

All the numbers are :class:`SensorConfig` fields, set from the generator's config (``sensor=d435`` selects the
stereo camera's settings; the default is the glass-only model of generator 1.2).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from transdiff.synth.photo import LUMINANCE_WEIGHTS

#: What happened at each pixel (the ``outcome`` map of :func:`simulate_depth`).
OBSERVED, HOLE, SEE_THROUGH, NOISY_SURFACE, EDGE_DROPOUT, OUT_OF_RANGE, STEREO_SHADOW, MATCH_DROPOUT = range(
    8
)


@dataclass
class SensorConfig:
    #: share of an object's glass pixels without depth, drawn per object from this range
    hole_fraction: tuple[float, float] = (0.2, 0.6)
    #: share of an object's glass pixels that return the depth behind the glass, drawn per object
    see_through_fraction: tuple[float, float] = (0.2, 0.5)
    #: standard deviation (m) of the glass-surface hits that remain
    surface_noise_std: float = 0.008
    #: surface hits favour pixels this close (px) to the object's silhouette ...
    edge_band_px: int = 2
    #: ... and pixels whose RGB luminance exceeds this (specular highlights)
    highlight_luminance: float = 0.85
    #: size (px) of the failure patches on glass
    patch_sigma_px: float = 2.5
    #: noise std (m) = noise_base + noise_quadratic * z^2, like a stereo sensor's
    noise_base: float = 0.0005
    noise_quadratic: float = 0.0015
    #: depth unit of the sensor (m): 1 mm for a RealSense D435 in its default mode
    quantisation: float = 0.001
    #: a depth jump (m) between neighbours that counts as an edge, and the chance an edge pixel drops out
    edge_threshold: float = 0.02
    edge_dropout_probability: float = 0.4
    #: working range (m); returns outside it are 0
    min_depth: float = 0.15
    max_depth: float = 3.0
    #: the active stereo camera's failures off the glass too (module docstring); off: generator 1.2's model
    stereo: bool = False
    #: distance (m) from the imager the depth is seen from to the second imager, on its right (D435: 50 mm)
    baseline_m: float = 0.05
    #: share of the frame's pixels lost to matching failures, drawn per frame from this range
    dropout_fraction: tuple[float, float] = (0.0, 0.35)
    #: size (px) of the matching-failure blobs
    dropout_sigma_px: float = 3.0
    #: how much more likely a far pixel fails: the blob score rises by this much per metre of depth
    dropout_per_metre: float = 1.0


def depth_edges(depth: np.ndarray, threshold: float) -> np.ndarray:
    """Pixels with a 4-neighbour whose depth differs by more than ``threshold`` (either side of the jump)."""
    edges = np.zeros(depth.shape, bool)
    vertical = np.abs(np.diff(depth, axis=0)) > threshold
    horizontal = np.abs(np.diff(depth, axis=1)) > threshold
    edges[1:] |= vertical
    edges[:-1] |= vertical
    edges[:, 1:] |= horizontal
    edges[:, :-1] |= horizontal
    return edges


def stereo_shadow(depth: np.ndarray, fx: float, baseline_m: float) -> np.ndarray:
    """Pixels of ``depth`` (seen from the left imager) that an imager ``baseline_m`` to its right cannot see: a
    pixel at column u appears there at u - fx * baseline / z, and is hidden when a pixel to its right lands on or
    left of that (a nearer surface), or when it falls outside the second image (the left band)."""
    columns = np.arange(depth.shape[1], dtype=np.float64)
    with np.errstate(divide="ignore"):
        disparity = np.where(depth > 0, fx * baseline_m / depth, 0.0)
    seen_at = columns[None, :] - disparity
    # the leftmost place each pixel's right-hand neighbours land, from the right edge leftwards
    right_of = np.minimum.accumulate(seen_at[:, ::-1], axis=1)[:, ::-1]
    hidden = np.zeros(depth.shape, bool)
    hidden[:, :-1] = seen_at[:, :-1] >= right_of[:, 1:] - 1e-6
    return (hidden | (seen_at < 0)) & (depth > 0)


def _patch_field(shape: tuple[int, int], sigma: float, rng: np.random.Generator) -> np.ndarray:
    field = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), sigma)
    return field / (field.std() + 1e-9)


def simulate_depth(
    depth: np.ndarray,
    depth_behind: np.ndarray,
    instance: np.ndarray,
    transparent_ids: list[int],
    rgb: np.ndarray,
    rng: np.random.Generator,
    config: SensorConfig | None = None,
    fx: float | None = None,
) -> tuple[np.ndarray, np.ndarray, dict[int, dict[str, float]]]:
    """Raw sensor depth (H, W) float32 metres from the exact first-hit ``depth`` and the ``depth_behind`` glass.
    ``fx`` (the camera's focal length in pixels) is needed by the ``stereo`` model's shadows.

    Returns ``(raw, outcome, fractions)``: ``outcome`` labels each pixel (OBSERVED, HOLE, ...), and
    ``fractions[instance_id]`` gives the hole and see-through shares drawn for each glass object.
    """
    config = config or SensorConfig()
    raw = depth.astype(np.float64).copy()
    outcome = np.full(depth.shape, OBSERVED, np.uint8)
    luminance = rgb @ np.array(LUMINANCE_WEIGHTS)
    fractions: dict[int, dict[str, float]] = {}
    field = _patch_field(depth.shape, config.patch_sigma_px, rng)
    for instance_id in transparent_ids:
        pixels = instance == instance_id
        count = int(pixels.sum())
        if count == 0:
            continue
        holes = rng.uniform(*config.hole_fraction)
        see_through = min(rng.uniform(*config.see_through_fraction), 1.0 - holes)
        fractions[instance_id] = {"hole": holes, "see_through": see_through}
        inside = cv2.erode(pixels.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=config.edge_band_px)
        favoured = (pixels & ~inside.astype(bool)) | (pixels & (luminance > config.highlight_luminance))
        # rank the object's pixels: low scores become holes, then see-through, the highest stay surface hits
        score = field[pixels] + 3.0 * favoured[pixels] + 1e-3 * rng.standard_normal(count)
        order = np.argsort(score, kind="stable")
        labels = np.full(count, NOISY_SURFACE, np.uint8)
        n_holes, n_through = round(holes * count), round(see_through * count)
        labels[order[:n_holes]] = HOLE
        labels[order[n_holes : n_holes + n_through]] = SEE_THROUGH
        outcome[pixels] = labels
    through = outcome == SEE_THROUGH
    raw[through] = depth_behind[through]
    surface = outcome == NOISY_SURFACE
    raw[surface] += rng.normal(0.0, config.surface_noise_std, int(surface.sum()))

    valid = raw > 0
    std = config.noise_base + config.noise_quadratic * raw**2
    raw[valid] += rng.standard_normal(int(valid.sum())) * std[valid]
    if config.quantisation > 0:
        raw = np.round(raw / config.quantisation) * config.quantisation

    edges = depth_edges(depth, config.edge_threshold) & (outcome == OBSERVED)
    dropped = edges & (rng.random(depth.shape) < config.edge_dropout_probability)
    outcome[dropped] = EDGE_DROPOUT
    out_of_range = (raw < config.min_depth) | (raw > config.max_depth)
    outcome[out_of_range & (outcome != HOLE)] = OUT_OF_RANGE
    raw[(outcome == HOLE) | dropped | out_of_range] = 0.0
    if config.stereo:
        # the second imager sees the surfaces the first one ranges: the background through see-through glass
        _stereo_failures(raw, np.where(through, depth_behind, depth), outcome, rng, config, fx)
    return raw.astype(np.float32), outcome, fractions


def _stereo_failures(
    raw: np.ndarray,
    surfaces: np.ndarray,
    outcome: np.ndarray,
    rng: np.random.Generator,
    config: SensorConfig,
    fx: float | None,
) -> None:
    """The stereo camera's holes off and on the glass (module docstring), in place on ``raw``; the shadows from
    the exact ``surfaces`` that the two imagers see."""
    if fx is None:
        raise ValueError(
            "the stereo sensor model needs the camera's focal length: simulate_depth(..., fx=K[0, 0])"
        )
    shadow = stereo_shadow(surfaces, fx, config.baseline_m) & (raw > 0)
    outcome[shadow] = STEREO_SHADOW
    share = rng.uniform(*config.dropout_fraction)
    score = _patch_field(raw.shape, config.dropout_sigma_px, rng) + config.dropout_per_metre * raw
    returned = raw > 0
    if share > 0 and returned.any():
        threshold = np.quantile(score[returned], 1.0 - share)
        failed = returned & (score > threshold) & ~shadow
        outcome[failed] = MATCH_DROPOUT
        raw[failed] = 0.0
    raw[shadow] = 0.0
