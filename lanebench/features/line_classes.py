"""Solid / dashed labels of onboard marking pixels, from the shape of their connected components.

A blob longer than two of the map's dash lengths cannot be one dash: it is a solid line. A shorter
blob is a dash, unless it touches the edge of the visible ground, where a solid line or a longer
dash may simply be cut: then its class is unknown and it is matched against every marking. So a
solid/dashed flip cannot fit well: dashes find no solid paint to pair with, and the reverse.
"""

from __future__ import annotations

import cv2
import numpy as np

from lanebench.features.segment import Blobs, component_shapes
from lanebench.lanemap import LineClass


def edge_band(valid: np.ndarray, width_px: int = 2) -> np.ndarray:
    """Pixels within `width_px` of the edge of the visible ground (or of the image)."""
    v = np.pad(valid.astype(np.uint8), 1)
    inner = cv2.erode(v, np.ones((2 * width_px + 1, 2 * width_px + 1), np.uint8))[1:-1, 1:-1]
    return valid & (inner == 0)


def classify_pixels(
    mask: np.ndarray, edge: np.ndarray, resolution: float, dash_length: float | None, blobs: Blobs | None = None
) -> np.ndarray:
    """LineClass of every marking pixel of a 0/255 BEV mask, in np.nonzero(mask) order (`blobs`: the mask's, if known)."""
    rows, cols = np.nonzero(mask)
    if dash_length is None or len(rows) == 0:  # a map without dashes: every marking is one class
        return np.full(len(rows), LineClass.UNKNOWN, np.int8)
    labels, _, perimeter = component_shapes(mask, blobs)
    length = perimeter / 2.0 * resolution
    n = len(length)
    touches = np.bincount(labels[edge & (mask > 0)], minlength=n) > 0
    comp = np.where(length > 2.0 * dash_length, LineClass.SOLID, np.where(touches, LineClass.UNKNOWN, LineClass.DASHED))
    return comp.astype(np.int8)[labels[rows, cols]]
