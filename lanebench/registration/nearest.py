"""Nearest-neighbour indices over a 2-D target cloud: an O(1) raster lookup and an exact KD-tree.

The lookup rasterises the target once (cell size ~ map pixel) and precomputes, with OpenCV's
labelled distance transform, the nearest target point of every cell; queries are then one
array index per point. Distances are always measured to the real point, never to a cell.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np
from scipy.spatial import cKDTree


class NearestIndex(Protocol):
    points: np.ndarray

    def query(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance, index of the nearest target point) for each of the Nx2 query points."""
        ...


@dataclass
class GridLookup:
    """Precomputed nearest-target table over a raster that extends `margin` beyond the target.

    Exact to within half a cell; use the map resolution as the cell for map clouds.
    """

    points: np.ndarray
    cell: float = 0.005
    margin: float = 0.2
    _origin: np.ndarray = field(init=False, repr=False)
    _table: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        self.points = pts
        # Put the lowest point at a cell centre: map clouds sit on a grid of pixel centres, so with
        # cell = map resolution every point owns one cell and lookups carry no along-line bias.
        pad = np.ceil(self.margin / self.cell) * self.cell + 0.5 * self.cell
        lo = pts.min(axis=0) - pad
        hi = pts.max(axis=0) + pad
        self._origin = lo
        w = int(np.ceil((hi[0] - lo[0]) / self.cell)) + 1
        h = int(np.ceil((hi[1] - lo[1]) / self.cell)) + 1
        col = ((pts[:, 0] - lo[0]) / self.cell).astype(np.int64)
        row = ((pts[:, 1] - lo[1]) / self.cell).astype(np.int64)
        linear = row * w + col
        cells, first = np.unique(linear, return_index=True)  # sorted = OpenCV's row-major label order
        src = np.full((h, w), 255, np.uint8)
        src.flat[cells] = 0
        _, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, cv2.DIST_MASK_5, labelType=cv2.DIST_LABEL_PIXEL)
        point_of_label = np.concatenate([[0], first]).astype(np.int32)
        self._table = point_of_label[labels]

    def query(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, w = self._table.shape
        col = np.clip(((pts[..., 0] - self._origin[0]) / self.cell).astype(np.int64), 0, w - 1)
        row = np.clip(((pts[..., 1] - self._origin[1]) / self.cell).astype(np.int64), 0, h - 1)
        idx = self._table[row, col]
        diff = self.points[idx] - pts
        return np.sqrt(np.einsum("...i,...i->...", diff, diff)), idx


@dataclass
class KdTree:
    """Exact nearest neighbours with scipy's cKDTree."""

    points: np.ndarray
    _tree: cKDTree = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.points = np.asarray(self.points, dtype=np.float64)
        self._tree = cKDTree(self.points)

    def query(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d, idx = self._tree.query(pts.reshape(-1, 2))
        return d.reshape(pts.shape[:-1]), idx.reshape(pts.shape[:-1])


def build_index(kind: str, points: np.ndarray, *, cell: float, margin: float) -> NearestIndex:
    """Build the named nearest-neighbour index ('lookup' or 'kdtree') over Mx2 points."""
    if kind == "lookup":
        return GridLookup(points, cell=cell, margin=margin)
    if kind == "kdtree":
        return KdTree(points)
    raise ValueError(f"unknown nearest-neighbour index {kind!r} (expected 'lookup' or 'kdtree')")


def nn_scores(index: NearestIndex, pts: np.ndarray, max_distance: float) -> tuple[float, float, float]:
    """(NN RMSE over all points, RMSE of inliers, inlier fraction) of Nx2 points against an index."""
    d, _ = index.query(pts)
    inl = d < max_distance
    rmse = float(np.sqrt(np.mean(d**2))) if d.size else float("inf")
    inlier_rmse = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else float("inf")
    return rmse, inlier_rmse, float(inl.mean()) if d.size else 0.0
