"""Aerial-map lane features: glare suppression, white extraction, white-structure removal,
and the marking pixels as a world-metre point cloud (map.yaml conventions).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from lanebench.errors import require
from lanebench.features.segment import (
    WhiteSegmentation,
    brightness_and_saturation,
    remove_small_clusters,
    remove_wide_strokes,
    voxel_downsample,
    white_tophat_mask,
)
from lanebench.recording import MapInfo


@dataclass(frozen=True)
class AerialSettings:
    """Knobs of the map extractor (metres unless noted)."""

    segmentation: WhiteSegmentation = field(default_factory=WhiteSegmentation)
    glare_level: float = 1.6  # background brighter than this x median brightness is glare
    glare_min_area: float = 0.01  # m²; glare regions smaller than this are ignored
    glare_dilate: float = 0.03  # grow glare regions by this much before suppressing
    voxel: float = 0.0

    def validate(self) -> None:
        self.segmentation.validate("extractor.aerial")
        require(self.glare_level > 1.0, "extractor.aerial.glare_level", "must be > 1")
        require(self.voxel >= 0, "extractor.aerial.voxel", "must be >= 0")


@dataclass
class AerialFeatures:
    """The map's marking mask, the suppressed glare mask, and the cloud in world metres."""

    mask: np.ndarray
    glare: np.ndarray
    points: np.ndarray


def glare_mask(value: np.ndarray, resolution: float, cfg: AerialSettings) -> np.ndarray:
    """Large, very bright regions (specular reflections) as a uint8 mask."""
    k = max(3, round(4 * cfg.segmentation.max_line_width / resolution) | 1)
    background = cv2.morphologyEx(value, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    bright = (background > cfg.glare_level * max(float(np.median(value)), 8.0)).astype(np.uint8) * 255
    bright = remove_small_clusters(bright, int(cfg.glare_min_area / resolution**2))
    d = round(cfg.glare_dilate / resolution)
    if d > 0:
        bright = cv2.dilate(bright, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * d + 1, 2 * d + 1)))
    return bright


def extract_aerial(map_bgr: np.ndarray, info: MapInfo, cfg: AerialSettings) -> AerialFeatures:
    """Marking cloud of an aerial orthomosaic."""
    cfg.validate()
    res = info.resolution
    value, _ = brightness_and_saturation(map_bgr)
    glare = glare_mask(value, res, cfg)
    valid = glare == 0
    mask, _ = white_tophat_mask(map_bgr, valid, res, cfg.segmentation)
    mask = remove_wide_strokes(mask, cfg.segmentation.max_line_width / res)
    mask = remove_small_clusters(mask, int(cfg.segmentation.min_cluster_area / res**2))
    rows, cols = np.nonzero(mask)
    pts = voxel_downsample(info.pixel_to_world(cols, rows), cfg.voxel)
    return AerialFeatures(mask, glare, pts)
