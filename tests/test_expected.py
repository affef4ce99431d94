"""Negative information: a pose whose map shows paint in the camera's view that the camera did not see costs more
than the true pose, unless that paint lies in an unknown map region."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lanebench.camera import BevSpec
from lanebench.features.aerial import UnknownRegions
from lanebench.localizers.expected import DetectionRate, ViewGrid, cells_covered
from lanebench.recording import MapInfo

SPEC = BevSpec(x_min=0.15, x_max=1.5, y_min=-0.75, y_max=0.75, resolution=0.005)
CELL = 0.0375  # half the gate of a 0.3 m lane
POSE = np.array([2.0, 2.0, 0.0])  # vehicle frame = world frame shifted by (2, 2)


def line(y: float, step: float = 0.01) -> np.ndarray:
    """Points of a marking along x at lateral offset `y` across the whole view (vehicle frame)."""
    x = np.arange(SPEC.x_min + 0.02, SPEC.x_max - 0.02, step)
    return np.column_stack([x, np.full_like(x, y)])


def grid() -> ViewGrid:
    return ViewGrid.of(SPEC, np.ones(SPEC.shape, bool), CELL)


def test_missed_map_paint_makes_the_rival_cost_more() -> None:
    """The camera sees one line; the truth's map shows that line, the rival's map that line and a second one the
    camera did not see: the rival misses every cell of the second line, the truth none, so its cost is higher, by
    more than one dash's worth of cells."""
    g = grid()
    camera = line(0.0) + np.array([0.0, 0.004])  # a few millimetres of misregistration stay seen
    seen, occupied = g.seen(camera), g.occupied(camera)
    truth = g.counts(seen, occupied, line(0.0), POSE, None)
    rival = g.counts(seen, occupied, np.vstack([line(0.0), line(0.3)]), POSE, None)
    assert truth.missed == 0 and truth.expected > 30
    assert rival.missed >= 30 and rival.expected == truth.expected + rival.missed
    rate = DetectionRate()
    rate.add(truth)
    assert rate.detection > 0.95 and rate.false_alarm < 0.01
    free = cells_covered(0.16, 0.028, CELL, 0.014)  # one dash the camera cannot see is forgiven (HypothesisSet)
    assert 5 <= free < 20
    assert max(rival.missed - free, 0) * rate.miss_cost > max(truth.missed - free, 0) * rate.miss_cost + 10 * 3.0


def test_paint_in_unknown_regions_costs_nothing() -> None:
    """Where the map is unknown (glare) it cannot say whether paint is there: the rival's unseen line in such a
    region is not counted missed."""
    info = MapInfo(Path("m.png"), 0.01, (0.0, 0.0), 500, 500)
    mask = np.zeros((500, 500), bool)
    rows = slice(round(500 - (2.0 + 0.45) / 0.01), round(500 - (2.0 + 0.15) / 0.01))  # world y 2.15 .. 2.45
    mask[rows, :] = True
    g = grid()
    camera = line(0.0)
    counts = g.counts(g.seen(camera), g.occupied(camera), np.vstack([line(0.0), line(0.3)]), POSE, UnknownRegions(mask, info))
    assert counts.missed == 0 and counts.expected > 30


def test_miss_cost_follows_the_measured_detection_rate() -> None:
    """A camera that sees its map paint less often is punished less per missed cell, and not at all when it sees
    paint where the map has none as often as where it has some."""
    sharp, blurred, blind = DetectionRate(100, 100, 0, 100), DetectionRate(60, 100, 0, 100), DetectionRate(10, 100, 10, 100)
    assert sharp.miss_cost > blurred.miss_cost > 0.0
    assert blind.miss_cost == 0.0
