"""White-marking segmentation shared by the onboard and aerial extractors.

Markings are thin, bright and unsaturated. A white top-hat (image minus its morphological
opening with a kernel wider than any marking) keeps thin bright strokes and removes floor
gradients, large glare and wide white objects; dividing by the median brightness makes the
threshold follow exposure changes.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from lanebench.errors import require


@dataclass(frozen=True)
class WhiteSegmentation:
    """Thresholds of the white top-hat segmentation (widths in metres, converted per raster)."""

    max_line_width: float = 0.06  # strokes wider than this are not markings
    tophat_threshold: float = 0.25  # top-hat / median brightness of the ROI
    max_saturation: float = 0.35  # HSV saturation 0..1; white is unsaturated
    min_cluster_area: float = 0.0005  # m²; smaller connected blobs are noise

    def validate(self, prefix: str) -> None:
        require(self.max_line_width > 0, f"{prefix}.max_line_width", "must be > 0")
        require(self.tophat_threshold > 0, f"{prefix}.tophat_threshold", "must be > 0")
        require(0 < self.max_saturation <= 1, f"{prefix}.max_saturation", "must be in (0, 1]")
        require(self.min_cluster_area >= 0, f"{prefix}.min_cluster_area", "must be >= 0")


def brightness_and_saturation(bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(value 0..255 float32, saturation 0..1 float32) of a BGR image."""
    img = bgr.astype(np.float32)
    vmax = img.max(axis=2)
    vmin = img.min(axis=2)
    sat = (vmax - vmin) / np.maximum(vmax, 1.0)
    return vmax, sat


def white_tophat_mask(
    bgr: np.ndarray, valid: np.ndarray, resolution: float, cfg: WhiteSegmentation
) -> tuple[np.ndarray, np.ndarray]:
    """(mask uint8 0/255 of thin white strokes, top-hat response) inside `valid` of a raster."""
    value, sat = brightness_and_saturation(bgr)
    k = max(3, round(2 * cfg.max_line_width / resolution) | 1)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    tophat = cv2.morphologyEx(value, cv2.MORPH_TOPHAT, kernel)
    ref = float(np.median(value[valid])) if valid.any() else 1.0
    mask = (tophat > cfg.tophat_threshold * max(ref, 8.0)) & (sat < cfg.max_saturation) & valid
    return mask.astype(np.uint8) * 255, tophat


def remove_small_clusters(mask: np.ndarray, min_area_px: int) -> np.ndarray:
    """Drop 8-connected blobs smaller than min_area_px pixels."""
    if min_area_px <= 1:
        return mask
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_area_px
    return (keep[labels] * 255).astype(np.uint8)


def remove_wide_strokes(mask: np.ndarray, max_width_px: float) -> np.ndarray:
    """Drop blobs whose thickest part is wider than max_width_px (white objects, not tape)."""
    n, labels = cv2.connectedComponents(mask, connectivity=8)
    if n <= 1:
        return mask
    dist = cv2.distanceTransform(mask, cv2.DIST_L2, 3)
    thickest = np.zeros(n, np.float32)
    np.maximum.at(thickest, labels.ravel(), dist.ravel())
    keep = 2.0 * thickest <= max_width_px
    keep[0] = False
    return (keep[labels] * 255).astype(np.uint8)


def voxel_downsample(pts: np.ndarray, voxel: float) -> np.ndarray:
    """One point (the mean) per voxel of size `voxel` metres; voxel <= 0 keeps all."""
    if voxel <= 0 or len(pts) == 0:
        return pts
    keys = np.floor(pts / voxel).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    sums = np.zeros((len(counts), 2))
    np.add.at(sums, inverse.ravel(), pts)
    return sums / counts[:, None]
