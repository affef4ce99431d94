"""Camera optics and sensor: lens blur, vignetting, exposure (gain, gamma, white balance) and sensor noise."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np


@dataclass(frozen=True)
class Exposure:
    """Per-frame auto-exposure state: linear gain, tone gamma and per-channel (B, G, R) white-balance gains."""

    gain: float = 1.0
    gamma: float = 1.0
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class OnboardStyle:
    """Strength of the optical and sensor effects of the onboard camera (0 switches one off)."""

    blur_sigma: float = 0.7  # pixels, lens / focus blur
    vignetting: float = 0.25  # relative fall-off at the image corners
    read_noise: float = 2.0  # grey levels, signal-independent
    shot_noise: float = 0.35  # grey levels per sqrt(grey level), signal-dependent
    noise_scale: float = 1.0  # multiplies both noise terms


@lru_cache(maxsize=8)
def _vignette(height: int, width: int, strength: float) -> np.ndarray:
    """cos^4-like radial gain map (1 at the centre, 1 - strength at the corners)."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = ((xx - (width - 1) / 2) ** 2 + (yy - (height - 1) / 2) ** 2) / (((width - 1) / 2) ** 2 + ((height - 1) / 2) ** 2)
    return (1.0 - strength * r2**1.5).astype(np.float32)[..., None]


def exposure_lut(exposure: Exposure) -> np.ndarray:
    """(256, 1, 3) uint8 lookup table applying gain, gamma and white balance (saturating at 255)."""
    x = np.arange(256, dtype=np.float64)[:, None] / 255.0
    wb = np.asarray(exposure.white_balance, np.float64)[None, :]
    y = np.clip(exposure.gain * wb * x, 0.0, 1.0) ** exposure.gamma
    return np.round(255.0 * y).astype(np.uint8).reshape(256, 1, 3)


def apply_optics_and_sensor(
    scene: np.ndarray, exposure: Exposure, style: OnboardStyle, rng: np.random.Generator | None
) -> np.ndarray:
    """Radiance image (float32 BGR) to a camera frame (uint8): blur, vignetting, exposure, then noise if rng is given."""
    img = scene
    if style.blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), style.blur_sigma)
    if style.vignetting > 0:
        img = img * _vignette(img.shape[0], img.shape[1], float(style.vignetting))
    img8 = cv2.LUT(np.clip(img, 0, 255).astype(np.uint8), exposure_lut(exposure))
    if rng is None or style.noise_scale <= 0:
        return img8
    levels = np.arange(256, dtype=np.float32)
    sigma_lut = (style.noise_scale * np.sqrt(style.read_noise**2 + style.shot_noise**2 * levels)).astype(np.float32)
    noise = rng.standard_normal(img8.shape, dtype=np.float32)
    noise *= cv2.LUT(img8, sigma_lut)  # the same values as sigma_lut[img8], 5x faster
    noise += img8
    noise += np.float32(0.5)
    np.clip(noise, 0, 255, out=noise)
    return noise.astype(np.uint8)
