"""What a colour camera makes of the light a renderer computes: the RGB image a network meets on a real robot.

A render is a perfect camera: no sensor noise, no blur, no compression, exact white balance and exposure; a
real frame carries the camera's marks, and a network trained on renders alone meets them first on the robot.
:func:`photograph` takes the render (sRGB-encoded, in [0, 1]) through the steps of a camera, each drawn per scene
from :class:`PhotoConfig`'s ranges:

0. the path tracer's fireflies removed: a pixel whose luminance is more than ``firefly_threshold`` from its 5x5
   median's takes the median (the speckle on glass that no camera makes, and a network could learn as "glass");
1. exposure and white balance: one gain, and a gain per channel about it;
2. vignetting: the corners darker by ``strength * (r / r_corner)^2``;
3. optical blur: a Gaussian of ``blur_px`` standard deviation;
4. sensor noise: shot noise (variance ``shot_noise * signal``) and read noise (``read_noise`` std), per channel;
5. the sRGB curve, 8 bits and JPEG compression at ``jpeg_quality``.

Intel Open Image Denoise (``pyoidn`` 2.5, with and without albedo and normal images) changed the cpu profile's
renders by 0.04% a pixel and left the speckle on glass where it was, hence step 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Rec. 709 luminance weights of RGB (the firefly test here, the sensor model's specular highlights)
LUMINANCE_WEIGHTS = (0.2126, 0.7152, 0.0722)


@dataclass
class PhotoConfig:
    #: off: the render as it is (generator 1.2 and before)
    enabled: bool = False
    #: luminance difference from the 5x5 median above which a pixel is a firefly (0: keep them); at 0.06 a third of
    #: the cpu profile's glass pixels change and 0.5% of the rest
    firefly_threshold: float = 0.06
    #: exposure change in stops, drawn from this range
    exposure_ev: tuple[float, float] = (-0.4, 0.3)
    #: standard deviation of the log gain of each channel (white balance off by a few percent)
    white_balance: float = 0.05
    #: corner darkening, drawn from this range
    vignetting: tuple[float, float] = (0.0, 0.35)
    #: Gaussian blur std (px), drawn from this range
    blur_px: tuple[float, float] = (0.0, 0.8)
    #: shot-noise variance per unit of linear signal, and read-noise std (linear), drawn from these ranges
    shot_noise: tuple[float, float] = (0.0, 0.004)
    read_noise: tuple[float, float] = (0.0, 0.006)
    #: JPEG quality drawn from this range (100: nearly lossless)
    jpeg_quality: tuple[int, int] = (70, 95)


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear light in [0, 1] to the sRGB curve."""
    return np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * np.power(linear, 1.0 / 2.4) - 0.055).astype(
        np.float32
    )


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """The sRGB curve (clipped to [0, 1]) to linear light."""
    encoded = np.clip(np.asarray(encoded, dtype=np.float32), 0.0, 1.0)
    return np.where(encoded <= 0.04045, encoded / 12.92, ((encoded + 0.055) / 1.055) ** 2.4).astype(
        np.float32
    )


def remove_fireflies(rgb: np.ndarray, threshold: float) -> np.ndarray:
    """``rgb`` with every pixel whose luminance is more than ``threshold`` from that of its 5x5 median replaced by
    the median (bright and dark speckle alike; the speckle on glass is too dense for a 3x3 one); unchanged for
    ``threshold`` 0."""
    if threshold <= 0:
        return rgb
    median = cv2.medianBlur(np.ascontiguousarray(rgb, dtype=np.float32), 5)
    firefly = np.abs((rgb - median) @ np.array(LUMINANCE_WEIGHTS, np.float32)) > threshold
    return np.where(firefly[..., None], median, rgb).astype(np.float32)


def photograph(rgb: np.ndarray, rng: np.random.Generator, config: PhotoConfig) -> np.ndarray:
    """(H, W, 3) float32 sRGB in [0, 1]: ``rgb`` (a render, sRGB-encoded) as a camera would give it; unchanged
    when ``config.enabled`` is off. Every random draw comes from ``rng``, so a scene's photo is reproducible."""
    if not config.enabled:
        return rgb
    linear = srgb_decode(remove_fireflies(rgb, config.firefly_threshold))
    gain = 2.0 ** rng.uniform(*config.exposure_ev) * np.exp(rng.normal(0.0, config.white_balance, 3))
    height, width = linear.shape[:2]
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    radius2 = ((x - (width - 1) / 2) ** 2 + (y - (height - 1) / 2) ** 2) / (
        ((width - 1) / 2) ** 2 + ((height - 1) / 2) ** 2
    )
    linear = linear * gain.astype(np.float32) * (1.0 - rng.uniform(*config.vignetting) * radius2)[..., None]
    sigma = rng.uniform(*config.blur_px)
    if sigma > 0.05:
        linear = cv2.GaussianBlur(linear, (0, 0), sigma)
    shot, read = rng.uniform(*config.shot_noise), rng.uniform(*config.read_noise)
    noise_std = np.sqrt(shot * np.clip(linear, 0.0, None) + read**2)
    linear = np.clip(linear + rng.standard_normal(linear.shape).astype(np.float32) * noise_std, 0.0, 1.0)
    encoded = np.round(srgb_encode(linear) * 255.0).astype(np.uint8)
    quality = int(rng.integers(config.jpeg_quality[0], config.jpeg_quality[1] + 1))
    ok, jpeg = cv2.imencode(".jpg", encoded[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("OpenCV could not JPEG-encode the photo")
    return (cv2.imdecode(jpeg, cv2.IMREAD_COLOR)[..., ::-1] / 255.0).astype(np.float32)
