"""Points bucketed into square cells, so that those inside a small box are found in time independent
of how many points the whole map has (the paper localizer's ROI crop on a large map)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class PointGrid:
    """Mx2 points sorted by the `cell`-sized square they fall in, with each square's start (CSR)."""

    points: np.ndarray
    cell: float
    _lo: np.ndarray = field(init=False, repr=False)
    _shape: tuple[int, int] = field(init=False, repr=False)
    _order: np.ndarray = field(init=False, repr=False)
    _starts: np.ndarray = field(init=False, repr=False)
    _x: np.ndarray = field(init=False, repr=False)  # the points' coordinates as contiguous columns
    _y: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64).reshape(-1, 2)
        self._lo = np.array([pts[:, 0].min(), pts[:, 1].min()]) if len(pts) else np.zeros(2)
        ij = self._cells(pts)
        nx = int(ij[:, 0].max()) + 1 if len(pts) else 1
        ny = int(ij[:, 1].max()) + 1 if len(pts) else 1
        self._shape = (nx, ny)
        key = ij[:, 1] * nx + ij[:, 0]
        self._order = np.argsort(key, kind="stable")
        self._starts = np.searchsorted(key[self._order], np.arange(nx * ny + 1))
        self._x, self._y = pts[:, 0].copy(), pts[:, 1].copy()

    def in_rectangle(self, centre: np.ndarray, half_length: float, half_width: float) -> np.ndarray:
        """Ascending indices of the points inside the rectangle of the given half sides around `centre` (x, y,
        heading), its length along the heading: the cells under its bounding square, then a test per point."""
        c, s = np.cos(centre[2]), np.sin(centre[2])
        reach = np.hypot(half_length, half_width)  # the rectangle lies in this square around its centre
        idx = self.in_box(centre[:2] - reach, centre[:2] + reach)
        dx, dy = self._x.take(idx) - centre[0], self._y.take(idx) - centre[1]
        inside = np.abs(dx * c + dy * s) <= half_length
        inside &= np.abs(dy * c - dx * s) <= half_width
        return idx[inside]

    def _cells(self, pts: np.ndarray) -> np.ndarray:
        return np.floor((pts - self._lo) / self.cell).astype(np.int64)

    def in_box(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Ascending indices of every point with lo <= point <= hi (and of a few more nearby: filter them)."""
        nx, ny = self._shape
        (i0, j0), (i1, j1) = self._cells(np.array([lo, hi], dtype=np.float64))
        i0, i1 = max(i0, 0), min(i1, nx - 1)
        j0, j1 = max(j0, 0), min(j1, ny - 1)
        if i0 > i1 or j0 > j1:
            return np.zeros(0, np.int64)
        runs = [self._order[self._starts[j * nx + i0] : self._starts[j * nx + i1 + 1]] for j in range(j0, j1 + 1)]
        return np.sort(np.concatenate(runs))
