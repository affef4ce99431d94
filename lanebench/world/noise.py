"""Seeded random streams per named component and smooth procedural noise fields."""

from __future__ import annotations

import zlib

import cv2
import numpy as np


def rng_for(seed: int, *keys: str | int) -> np.random.Generator:
    """An independent generator for (seed, component, ...): changing one component never shifts another's stream."""
    words = [int(seed) & 0xFFFFFFFF]
    for k in keys:
        words.append(zlib.crc32(k.encode()) if isinstance(k, str) else int(k) & 0xFFFFFFFF)
    return np.random.default_rng(np.random.SeedSequence(words))


def smooth_field(shape: tuple[int, int], cell_px: float, rng: np.random.Generator) -> np.ndarray:
    """Float32 random field of unit std whose features are about cell_px pixels wide (blurred, upsampled noise)."""
    h, w = shape
    cell = max(float(cell_px), 1.0)
    gh, gw = int(np.ceil(h / cell)) + 4, int(np.ceil(w / cell)) + 4
    small = rng.standard_normal((gh, gw)).astype(np.float32)
    small = cv2.GaussianBlur(small, (0, 0), 0.7, borderType=cv2.BORDER_REFLECT)
    big = cv2.resize(small, (int(gw * cell), int(gh * cell)), interpolation=cv2.INTER_CUBIC)
    o = int(2 * cell)
    out = big[o : o + h, o : o + w]
    sample = out[::4, ::4]  # statistics from a subsample: same to ~1e-3, four times cheaper
    return (out - np.float32(sample.mean())) * np.float32(1.0 / max(float(sample.std()), 1e-6))


def fractal_field(
    shape: tuple[int, int], cells_px: tuple[float, ...], weights: tuple[float, ...], rng: np.random.Generator
) -> np.ndarray:
    """Weighted sum of smooth fields at several feature sizes (unit-std octaves, not renormalised)."""
    out = np.zeros(shape, np.float32)
    for cell, wgt in zip(cells_px, weights, strict=True):
        out += np.float32(wgt) * smooth_field(shape, cell, rng)
    return out


def smooth_series(n: int, kernel_sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Length-n smooth random series of unit std (Gaussian-filtered white noise; a prefix of a longer run is identical)."""
    sigma = max(float(kernel_sigma), 1e-3)
    half = int(np.ceil(4 * sigma))
    z = rng.standard_normal(n + 2 * half)
    k = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    k /= np.sqrt(np.sum(k**2))
    return np.convolve(z, k, mode="valid")[:n]
