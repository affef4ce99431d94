"""Negative information: the paint a pose's map predicts in the camera's view that the camera did not see.

The likelihood field scores the camera's points only, so a pose whose map holds more paint in view is never
punished for the paint the camera missed, and is favoured (more chances for a point to fit). The expected-vs-seen
model of AMCL's beam model and YabLoc closes that gap: the camera's visible ground is cut into a coarse grid
(cells half the gate); a cell where the map holds paint (not in or beside an unknown region, wholly visible) is
seen when the camera has a marking point in it or a neighbouring cell (within about the gate). Under a pose, each
such cell the camera left empty costs log((1 - f) / (1 - d)): the log-likelihood ratio of an empty cell with paint
(missed with probability 1 - d) against one without (empty with probability 1 - f), d the measured detection rate
and f the measured false-alarm rate. The seen cells are the field's business (it scores those points already).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from lanebench.camera import BevSpec
from lanebench.features.aerial import UnknownRegions
from lanebench.geometry import transform_points

NEIGHBOURS = np.ones((3, 3), bool)


@dataclass(frozen=True)
class Counts:
    """One pose's expected-vs-seen cell counts on one frame."""

    expected: int  # cells where the map shows paint (known, wholly visible)
    missed: int  # of those, cells the camera left empty
    empty: int  # cells where the map shows no paint, not beside any (known, wholly visible)
    alarms: int  # of those, cells where the camera saw paint


@dataclass(frozen=True)
class ViewGrid:
    """The camera's visible ground (BEV ROI) on a grid of `cell` metres, in the vehicle frame."""

    spec: BevSpec
    cell: float
    visible: np.ndarray  # (R, C) bool: cells wholly in the visible ground, a cell away from its edge
    centres: np.ndarray  # (K, 2) vehicle-frame centres of the visible cells

    @classmethod
    def of(cls, spec: BevSpec, roi: np.ndarray, cell: float) -> ViewGrid:
        """Cells of the BEV whose every pixel, and every neighbour's, is in `roi` (the extractor's valid ground): a
        marking the edge of the view cuts is seen in part or not at all (on the kidney, paint in the cells along
        the view's right edge was missed in 80-100 % of frames at the true pose)."""
        rows, cols = np.nonzero(roi)
        g = cls._index(spec, cell, spec.pixel_to_vehicle(cols, rows))
        shape = cls._shape(spec, cell)
        count = np.zeros(shape, np.int64)
        np.add.at(count, (g[0], g[1]), 1)
        visible = ndimage.binary_erosion(count >= np.floor(cell / spec.resolution) ** 2, NEIGHBOURS)
        i, j = np.nonzero(visible)
        centres = np.column_stack([spec.x_min + (i + 0.5) * cell, spec.y_min + (j + 0.5) * cell])
        return cls(spec, cell, visible, centres)

    @staticmethod
    def _shape(spec: BevSpec, cell: float) -> tuple[int, int]:
        return int(np.ceil((spec.x_max - spec.x_min) / cell)), int(np.ceil((spec.y_max - spec.y_min) / cell))

    @staticmethod
    def _index(spec: BevSpec, cell: float, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        shape = ViewGrid._shape(spec, cell)
        i = np.clip(np.floor((pts[:, 0] - spec.x_min) / cell).astype(np.int64), 0, shape[0] - 1)
        j = np.clip(np.floor((pts[:, 1] - spec.y_min) / cell).astype(np.int64), 0, shape[1] - 1)
        return i, j

    def occupied(self, pts: np.ndarray) -> np.ndarray:
        """(R, C) bool: cells holding one of the vehicle-frame points `pts` (points outside the BEV dropped)."""
        s = self.spec
        inside = (pts[:, 0] >= s.x_min) & (pts[:, 0] < s.x_max) & (pts[:, 1] >= s.y_min) & (pts[:, 1] < s.y_max)
        out = np.zeros(self.visible.shape, bool)
        out[self._index(s, self.cell, pts[inside])] = True
        return out

    def seen(self, camera_pts: np.ndarray) -> np.ndarray:
        """Cells within one cell of a camera marking point: a map marking there counts as seen."""
        return ndimage.binary_dilation(self.occupied(camera_pts), NEIGHBOURS)

    def counts(
        self, seen: np.ndarray, camera: np.ndarray, map_pts: np.ndarray, pose: np.ndarray, unknown: UnknownRegions | None
    ) -> Counts:
        """Expected-vs-seen counts of a pose: `map_pts` its map's marking points in view (vehicle frame), `seen` and
        `camera` the frame's dilated and plain camera cells; cells in or beside an unknown map region are left out
        (the map cannot say whether paint is there)."""
        known = self.visible.copy()
        if unknown is not None:
            dark = np.zeros_like(known)
            dark[self.visible] = unknown.covers(transform_points(pose, self.centres))
            known &= ~ndimage.binary_dilation(dark, NEIGHBOURS)
        paint = self.occupied(map_pts)
        expected = paint & known
        empty = known & ~ndimage.binary_dilation(paint, NEIGHBOURS)
        return Counts(int(expected.sum()), int((expected & ~seen).sum()), int(empty.sum()), int((empty & camera).sum()))


@dataclass
class DetectionRate:
    """The camera's measured detection and false-alarm rates of map paint, pooled over frames (Laplace's rule),
    at each frame's best-fitting pose."""

    hits: int = 0
    expected: int = 0
    alarms: int = 0
    empty: int = 0

    def add(self, c: Counts) -> None:
        self.hits += c.expected - c.missed
        self.expected += c.expected
        self.alarms += c.alarms
        self.empty += c.empty

    @property
    def detection(self) -> float:
        return (self.hits + 1) / (self.expected + 2)

    @property
    def false_alarm(self) -> float:
        return (self.alarms + 1) / (self.empty + 2)

    @property
    def miss_cost(self) -> float:
        """Negative log-likelihood ratio of an empty cell where the map shows paint, against one without paint."""
        return max(float(np.log((1.0 - self.false_alarm) / (1.0 - self.detection))), 0.0)


def cells_covered(length: float, width: float, cell: float, spacing: float) -> int:
    """The most grid cells of side `cell` a `length` x `width` marking (sampled every `spacing`, as the map's cloud is
    thinned) covers, over its orientations and placements: what one dash the camera cannot see (worn, hidden) can
    cost a true pose (12 cells for a 16 cm dash on 3.75 cm cells, not the 5 of its length along the grid)."""
    along = np.arange(-length / 2, length / 2 + 1e-9, spacing)
    across = np.arange(-width / 2, width / 2 + 1e-9, spacing)
    paint = np.stack(np.meshgrid(along, across), axis=-1).reshape(-1, 2)
    most = 0
    for angle in np.arange(0.0, np.pi / 2 + 1e-9, spacing / length):  # the far end moves by one spacing a step
        c, s = np.cos(angle), np.sin(angle)
        turned = paint @ np.array([[c, s], [-s, c]])
        for dx in np.arange(0.0, cell, spacing):
            for dy in np.arange(0.0, cell, spacing):
                most = max(most, len(np.unique(np.floor((turned + np.array([dx, dy])) / cell).astype(np.int64), axis=0)))
    return most
