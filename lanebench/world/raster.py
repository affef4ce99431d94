"""World-aligned raster grids (ROS map convention, same maths as MapInfo) and polygon rasterisation."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from lanebench.world.markings import Marking

_SHIFT = 6  # fixed-point bits for sub-pixel polygon vertices in cv2.fillPoly


@dataclass(frozen=True)
class Grid:
    """A north-up raster over the world: origin = world (x, y) of the lower-left corner, square pixels."""

    origin: tuple[float, float]
    resolution: float
    width: int
    height: int

    @classmethod
    def covering(cls, bounds: Sequence[float], resolution: float, multiple: int = 1) -> Grid:
        """Smallest grid with origin on a multiple of resolution covering (x_min, x_max, y_min, y_max)."""
        x0 = math.floor(bounds[0] / resolution) * resolution
        y0 = math.floor(bounds[2] / resolution) * resolution
        w = math.ceil((bounds[1] - x0) / resolution / multiple) * multiple
        h = math.ceil((bounds[3] - y0) / resolution / multiple) * multiple
        return cls((round(x0, 9), round(y0, 9)), resolution, int(w), int(h))

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the grid."""
        return (self.height, self.width)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the grid in world metres."""
        x0, y0 = self.origin
        return (x0, x0 + self.width * self.resolution, y0, y0 + self.height * self.resolution)

    def world_to_pixel(self, pts: np.ndarray) -> np.ndarray:
        """Nx2 world metres to continuous (u, v), pixel centres at integers (as MapInfo.world_to_pixel)."""
        pts = np.asarray(pts, dtype=np.float64)
        u = (pts[:, 0] - self.origin[0]) / self.resolution - 0.5
        v = self.height - (pts[:, 1] - self.origin[1]) / self.resolution - 0.5
        return np.column_stack([u, v])

    def pixel_to_world(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Pixel (col, row) centres to Nx2 world metres (as MapInfo.pixel_to_world)."""
        x = self.origin[0] + (np.asarray(u, dtype=np.float64) + 0.5) * self.resolution
        y = self.origin[1] + (self.height - np.asarray(v, dtype=np.float64) - 0.5) * self.resolution
        return np.column_stack([x, y])

    def affine_from(self, other: Grid) -> np.ndarray:
        """2x3 matrix taking pixel (u, v) of this grid to pixel coordinates of `other` (for cv2.warpAffine)."""
        k = self.resolution / other.resolution
        ou = (self.origin[0] - other.origin[0]) / other.resolution + 0.5 * k - 0.5
        ov = other.height - (self.origin[1] - other.origin[1]) / other.resolution - (self.height - 0.5) * k - 0.5
        return np.array([[k, 0.0, ou], [0.0, k, ov]])


def _fixed(grid: Grid, ring: np.ndarray, corner: tuple[int, int]) -> np.ndarray:
    """World ring to fixed-point cv2.fillPoly vertices relative to a patch corner."""
    uv = grid.world_to_pixel(ring) - np.array(corner)
    return np.round(uv * (1 << _SHIFT)).astype(np.int32).reshape(-1, 1, 2)


def fill_rings(grid: Grid, rings: Iterable[np.ndarray], antialias: bool = False) -> tuple[np.ndarray, tuple[int, int]] | None:
    """Even-odd fill of world-metre rings: (uint8 coverage 0..255 over the rings' bounding box, (col, row) corner)."""
    rings = list(rings)
    uv = grid.world_to_pixel(np.vstack(rings))
    c0 = max(0, int(np.floor(uv[:, 0].min())) - 2)
    r0 = max(0, int(np.floor(uv[:, 1].min())) - 2)
    c1 = min(grid.width, int(np.ceil(uv[:, 0].max())) + 3)
    r1 = min(grid.height, int(np.ceil(uv[:, 1].max())) + 3)
    if c1 <= c0 or r1 <= r0:
        return None
    line = cv2.LINE_AA if antialias else cv2.LINE_8
    acc = np.zeros((r1 - r0, c1 - c0), np.float32)
    for ring in rings:
        tmp = np.zeros_like(acc, dtype=np.uint8)
        cv2.fillPoly(tmp, [_fixed(grid, ring, (c0, r0))], 255, lineType=line, shift=_SHIFT)
        a = tmp.astype(np.float32) / 255.0
        acc = acc + a - 2.0 * acc * a  # even-odd combination (exact XOR for binary coverage)
    return np.round(acc * 255.0).astype(np.uint8), (c0, r0)


def rasterise_markings(markings: Iterable[Marking], grid: Grid, antialias: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(coverage uint8 0/255 — or 0..255 with antialias —, labels uint8 0 none / 1 solid / 2 dashed) on the grid."""
    cover = np.zeros(grid.shape, np.uint8)
    labels = np.zeros(grid.shape, np.uint8)
    for m in markings:
        res = fill_rings(grid, m.rings, antialias)
        if res is None:
            continue
        patch, (c0, r0) = res
        h, w = patch.shape
        view = cover[r0 : r0 + h, c0 : c0 + w]
        np.maximum(view, patch, out=view)
        lab = labels[r0 : r0 + h, c0 : c0 + w]
        lab[patch >= 128] = int(m.kind)
    return cover, labels
