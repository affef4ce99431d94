"""Nearest-neighbour indices over a 2-D target cloud: an O(1) raster lookup and an exact KD-tree.

The lookup rasterises the target once (cell size ~ map pixel) and precomputes, with OpenCV's
labelled distance transform, the nearest target point of every cell; queries are then one
table read per point (`cv2.remap`, nearest). Distances are always measured to the real point,
never to a cell.

Both indices also answer in a *local frame* (world = origin + scale * local, points as complex64
x + iy), which is what the batched ICP and the shared scoring use: float32 stays exact to well
under a micrometre there, and for the lookup the local frame is the raster's own pixel frame.
"""

from __future__ import annotations

import copy
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np
from scipy.spatial import cKDTree

_REMAP_LIMIT = 32000  # cv2.remap addresses its source table and its query maps with 16-bit rows / columns
MAP_TABLE_MAX_CELLS = 50_000_000  # a map-wide nearest table holds 12 bytes a cell (labels, table): about 0.6 GB here
PAGE_CELLS = 2048  # side of a large map's table pages (cells): 50 MB each, a target up to half of it fits one
PAGES_KEPT = 4
_REMAP_COLUMNS = 16384  # queries go through remap as rows of this many points, at most _REMAP_LIMIT rows per call


@contextmanager
def opencv_single_thread() -> Iterator[None]:
    """Run OpenCV single-threaded inside the block, restoring its thread count after.

    The lookup's remaps and gemms are small: OpenCV's thread pool gains nothing on them and, when
    another process holds the other core, a parallel call can stall for a scheduler slice.
    """
    previous = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(previous)


class NearestIndex(Protocol):
    points: np.ndarray
    origin: np.ndarray  # world position of local (0, 0)
    scale: float  # metres per local unit

    def query(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance, index of the nearest target point) for each of the ...x2 world query points."""
        ...

    def nearest_local(self, p: np.ndarray) -> np.ndarray:
        """Nearest target point (local frame, complex64) of each complex64 local query point, in a new array."""
        ...


def centroid(points: np.ndarray) -> np.ndarray:
    """Mean of Mx2 points (1-D reductions: much faster than reducing axis 0 of an Mx2 array); origin if empty."""
    return np.array([points[:, 0].mean(), points[:, 1].mean()]) if len(points) else np.zeros(2)


def to_local(index: NearestIndex, world: np.ndarray) -> np.ndarray:
    """...x2 world points as complex64 local-frame points of `index`."""
    loc = (np.asarray(world, dtype=np.float64) - index.origin) / index.scale
    return (loc[..., 0] + 1j * loc[..., 1]).astype(np.complex64)


@dataclass
class GridLookup:
    """Precomputed nearest-target table over a raster that extends `margin` beyond the target.

    Exact to within half a cell; use the map resolution as the cell for map clouds. The local
    frame is the raster's pixel frame: local (i, j) is the centre of column i, row j.
    A lookup of the whole map answers for any part of it through `window`, without a new table.
    """

    points: np.ndarray
    cell: float = 0.005
    margin: float = 0.2
    origin: np.ndarray = field(init=False, repr=False)
    scale: float = field(init=False, repr=False)
    _corner: np.ndarray = field(init=False, repr=False)
    _labels: np.ndarray = field(init=False, repr=False)  # (H, W) int32 distance-transform label of each cell
    _point_of_label: np.ndarray = field(init=False, repr=False)
    _table: np.ndarray = field(init=False, repr=False)  # (H, W, 2) float32 local coordinates of the nearest point
    _offset: np.complex64 = field(init=False, repr=False)  # local frame of the table minus this lookup's (windows)

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        self.points = pts
        lo, w, h = self._raster(pts, self.margin)
        self._corner = lo
        self.origin = lo + 0.5 * self.cell
        self.scale = float(self.cell)
        self._offset = np.complex64(0)
        col = ((pts[:, 0] - lo[0]) / self.cell).astype(np.int64)
        row = ((pts[:, 1] - lo[1]) / self.cell).astype(np.int64)
        cells, first = np.unique(row * w + col, return_index=True)  # sorted = OpenCV's row-major label order
        src = np.full((h, w), 255, np.uint8)
        src.reshape(-1)[cells] = 0
        _, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, cv2.DIST_MASK_5, labelType=cv2.DIST_LABEL_PIXEL)
        self._labels = labels
        self._point_of_label = np.concatenate([[0], first]).astype(np.int32)
        local = ((pts - self.origin) / self.cell).astype(np.float32)
        label_xy = np.empty(len(first) + 1, np.complex64)  # one 8-byte gather fills both coordinates
        label_xy[0] = 0.0
        label_xy[1:].view(np.float32).reshape(-1, 2)[:] = local[first]
        self._table = label_xy.take(labels).view(np.float32).reshape(h, w, 2)

    def _raster(self, pts: np.ndarray, margin: float) -> tuple[np.ndarray, int, int]:
        """(lower corner, columns, rows) of the raster around `pts`, `margin` wide on every side.

        The lowest point sits at a cell centre: map clouds sit on a grid of pixel centres, so with
        cell = map resolution every point owns one cell and lookups carry no along-line bias.
        """
        pad = np.ceil(margin / self.cell) * self.cell + 0.5 * self.cell
        xs, ys = pts[:, 0], pts[:, 1]  # (1-D reductions: much faster than reducing axis 0 of an Mx2 array)
        lo = np.array([xs.min(), ys.min()]) - pad
        hi = np.array([xs.max(), ys.max()]) + pad
        return lo, int(np.ceil((hi[0] - lo[0]) / self.cell)) + 1, int(np.ceil((hi[1] - lo[1]) / self.cell)) + 1

    def window(self, target: np.ndarray, margin: float) -> GridLookup:
        """The lookup of `target`, a subset of these points (a map ROI), read from this table instead of built.

        It has the raster, local frame and border of `GridLookup(target, margin=margin)`, so queries near the
        target get the same nearest point; its cells name the nearest of *all* these points, which differs only
        for a query whose nearest point is not in `target` (farther from the target than from the rest). A target
        off this raster's grid, or reaching beyond it, gets its own table: give this table a margin one cell
        wider, so that round-off in the last column never does that.
        """
        tgt = np.asarray(target, dtype=np.float64).reshape(-1, 2)
        lo, w, h = self._raster(tgt, margin)
        shift = (lo - self._corner) / self.cell
        c0, r0 = (int(v) for v in np.rint(shift))
        rows, cols = self._labels.shape
        aligned = np.abs(shift - (c0, r0)).max() < 1e-6
        if not (aligned and c0 >= 0 and r0 >= 0 and c0 + w <= cols and r0 + h <= rows):
            return GridLookup(tgt, cell=self.cell, margin=margin)
        view = copy.copy(self)
        view.margin = margin
        view._corner = lo
        view.origin = lo + 0.5 * self.cell
        view._labels = self._labels[r0 : r0 + h, c0 : c0 + w]
        view._table = self._table[r0 : r0 + h, c0 : c0 + w]
        view._offset = self._offset + np.complex64(c0 + 1j * r0)
        return view

    def query(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, w = self._labels.shape
        col = np.clip(((pts[..., 0] - self._corner[0]) / self.cell).astype(np.int64), 0, w - 1)
        row = np.clip(((pts[..., 1] - self._corner[1]) / self.cell).astype(np.int64), 0, h - 1)
        idx = self._point_of_label.take(self._labels[row, col])
        diff = self.points[idx] - pts
        return np.sqrt(np.einsum("...i,...i->...", diff, diff)), idx

    def nearest_local(self, p: np.ndarray) -> np.ndarray:
        h, w = self._labels.shape
        if max(h, w) < _REMAP_LIMIT:
            q = self._remap(np.ascontiguousarray(p, dtype=np.complex64))
        else:
            col = np.clip(np.rint(p.real), 0, w - 1).astype(np.int64)
            row = np.clip(np.rint(p.imag), 0, h - 1).astype(np.int64)
            q = self._table[row, col].view(np.complex64)[..., 0]
        if self._offset:
            q -= self._offset  # exact: map points sit on whole cells of both frames
        return q

    def _remap(self, p: np.ndarray) -> np.ndarray:
        """Table lookup of complex64 points by cv2.remap, in chunks small enough for its 16-bit query maps."""
        if p.ndim == 2 and max(p.shape) < _REMAP_LIMIT:  # the common case (K starts x N points): one call, no copy
            return self._remap_block(p)
        flat = p.reshape(-1)
        cols = min(_REMAP_COLUMNS, max(flat.size, 1))
        rows = -(-flat.size // cols)
        grid = np.zeros(rows * cols, np.complex64)
        grid[: flat.size] = flat
        grid = grid.reshape(rows, cols)
        out = np.concatenate([self._remap_block(grid[r : r + _REMAP_LIMIT - 1]) for r in range(0, rows, _REMAP_LIMIT - 1)])
        return out.reshape(-1)[: flat.size].reshape(p.shape)

    def _remap_block(self, block: np.ndarray) -> np.ndarray:
        """One cv2.remap of a 2-D complex64 block whose sides are both under _REMAP_LIMIT."""
        coords = block.view(np.float32).reshape(*block.shape, 2)
        out = cv2.remap(self._table, coords, None, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
        return out.view(np.complex64).reshape(block.shape)


@dataclass
class KdTree:
    """Exact nearest neighbours with scipy's cKDTree; the local frame is metres from the target centroid."""

    points: np.ndarray
    origin: np.ndarray = field(init=False, repr=False)
    scale: float = field(init=False, repr=False, default=1.0)
    _tree: cKDTree = field(init=False, repr=False)
    _local: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.points = np.asarray(self.points, dtype=np.float64)
        self.origin = centroid(self.points)
        self._tree = cKDTree(self.points)
        self._local = to_local(self, self.points)

    def query(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d, idx = self._tree.query(pts.reshape(-1, 2))
        return d.reshape(pts.shape[:-1]), idx.reshape(pts.shape[:-1])

    def nearest_local(self, p: np.ndarray) -> np.ndarray:
        world = np.stack([p.real, p.imag], axis=-1).astype(np.float64) * self.scale + self.origin
        _, idx = self._tree.query(world.reshape(-1, 2))
        return self._local.take(idx).reshape(p.shape)


def build_index(kind: str, points: np.ndarray, *, cell: float, margin: float) -> NearestIndex:
    """Build the named nearest-neighbour index ('lookup' or 'kdtree') over Mx2 points."""
    if kind == "lookup":
        return GridLookup(points, cell=cell, margin=margin)
    if kind == "kdtree":
        return KdTree(points)
    raise ValueError(f"unknown nearest-neighbour index {kind!r} (expected 'lookup' or 'kdtree')")


@dataclass
class TargetCache:
    """The nearest index of the last target, rebuilt only when a different cloud arrives.

    After `set_map`, targets are parts of that map cloud (ROI crops) and a lookup index is a window of a table
    built once (`GridLookup.window`) instead of a table of its own: the map's one table, or, for a map whose
    raster would exceed MAP_TABLE_MAX_CELLS, one of the overlapping pages (PAGE_CELLS squares at half-page
    steps, each a table of the map points inside it) the car has visited, the last PAGES_KEPT of them kept. A
    target fits a page when its extent is at most half a page: the per-frame cost does not grow with the map.
    """

    nearest: str
    cell: float
    margin: float
    _target: np.ndarray | None = field(default=None, init=False, repr=False)
    _index: NearestIndex | None = field(default=None, init=False, repr=False)
    _map: GridLookup | None = field(default=None, init=False, repr=False)
    _cloud: np.ndarray | None = field(default=None, init=False, repr=False)  # paged map: its cloud, lower corner ...
    _base: np.ndarray = field(default_factory=lambda: np.zeros(2), init=False, repr=False)
    _pages: dict[tuple[int, int], GridLookup] = field(default_factory=dict, init=False, repr=False)  # ... tables by page

    def set_map(self, cloud: np.ndarray) -> None:
        """Index the whole map cloud (Mx2) once (in pages when large); the targets that follow are subsets of it."""
        self._target = self._index = self._map = self._cloud = None
        self._pages = {}
        cloud = np.asarray(cloud, dtype=np.float64).reshape(-1, 2)
        if self.nearest != "lookup" or len(cloud) == 0:
            return
        span = np.array([np.ptp(cloud[:, 0]), np.ptp(cloud[:, 1])]) + 2 * (self.margin + self.cell)
        if np.prod(np.ceil(span / self.cell) + 2) > MAP_TABLE_MAX_CELLS:
            self._cloud, self._base = cloud, cloud.min(axis=0)
            return
        with opencv_single_thread():
            self._map = GridLookup(cloud, cell=self.cell, margin=self.margin + self.cell)  # a cell to spare: see window

    def _page(self, tgt: np.ndarray) -> GridLookup | None:
        """The table of the page that holds `tgt` with its margin (built on first use), or None if none does."""
        assert self._cloud is not None
        step = 0.5 * PAGE_CELLS * self.cell
        lo, hi = ((tgt.min(axis=0) - self.margin - self._base) / step, (tgt.max(axis=0) + self.margin - self._base) / step)
        key = (int(np.floor(lo[0])), int(np.floor(lo[1])))
        if (hi >= np.array(key) + 2).any():
            return None
        if key not in self._pages:
            corner = self._base + step * np.array(key)
            inside = ((self._cloud >= corner) & (self._cloud < corner + 2 * step)).all(axis=1)
            if len(self._pages) >= PAGES_KEPT:
                del self._pages[next(iter(self._pages))]  # the oldest page
            with opencv_single_thread():
                self._pages[key] = GridLookup(self._cloud[inside], cell=self.cell, margin=self.margin + self.cell)
        return self._pages[key]

    def update(self, target: np.ndarray) -> bool:
        """Index `target` (Mx2) unless it equals the cached cloud; True if the index was rebuilt."""
        tgt = np.asarray(target, dtype=np.float64).reshape(-1, 2)
        if self._target is not None and self._target.shape == tgt.shape and np.array_equal(self._target, tgt):
            return False
        table = self._map if self._cloud is None or not len(tgt) else self._page(tgt)
        if table is not None and len(tgt):
            self._index = table.window(tgt, self.margin)
        else:
            with opencv_single_thread():
                self._index = build_index(self.nearest, tgt, cell=self.cell, margin=self.margin)
        self._target = tgt.copy()
        return True

    @property
    def index(self) -> NearestIndex:
        if self._index is None:
            raise RuntimeError("set_target() must be called before register()")
        return self._index


def nn_scores(index: NearestIndex, pts: np.ndarray, max_distance: float) -> tuple[float, float, float]:
    """(NN RMSE over all points, RMSE of inliers, inlier fraction) of Nx2 points against an index."""
    d, _ = index.query(pts)
    inl = d < max_distance
    rmse = float(np.sqrt(np.mean(d**2))) if d.size else float("inf")
    inlier_rmse = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else float("inf")
    return rmse, inlier_rmse, float(inl.mean()) if d.size else 0.0
