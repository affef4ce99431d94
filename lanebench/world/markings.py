"""Lane-marking geometry of a two-lane road in world metres: solid outer lines and a dashed centre line.

Each marking is a set of polygon rings combined by the even-odd rule (a closed solid line is an
annulus of two rings, a dash one ring), so it can be rasterised exactly at any resolution.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from lanebench.lanemap import COLOUR_NAMES as MARKING_COLOURS
from lanebench.world.track import Centreline


class MarkingKind(IntEnum):
    """Label values used in truth label images (0 means no marking)."""

    SOLID = 1
    DASHED = 2


@dataclass(frozen=True)
class RoadSpec:
    """Road cross-section and paint pattern; lane_width is the distance between adjacent marking centres."""

    lane_width: float = 0.30
    line_width: float = 0.025
    dash_length: float = 0.15
    gap_length: float = 0.15
    dash_drop: float = 0.0  # probability that a dash is missing (worn paint)
    centre_width: float | None = None  # width of the centre dashes (None: line_width)
    centre_colour: str = "white"  # white | yellow (Duckietown's and many roads' centre line)

    def __post_init__(self) -> None:
        if not (self.lane_width > self.line_width > 0 and self.dash_length > 0 and self.gap_length >= 0):
            raise ValueError(f"impossible road geometry: {self}")
        if not 0.0 <= self.dash_drop <= 1.0:
            raise ValueError(f"dash_drop must be within [0, 1], got {self.dash_drop}")
        if self.centre_colour not in MARKING_COLOURS:
            raise ValueError(f"centre_colour must be one of {', '.join(MARKING_COLOURS)}, got {self.centre_colour!r}")

    @property
    def dash_width(self) -> float:
        """Width of the centre dashes."""
        return self.line_width if self.centre_width is None else self.centre_width

    @property
    def half_width(self) -> float:
        """Distance from the centreline to the outer edge of the paint."""
        return self.lane_width + self.line_width / 2


@dataclass(frozen=True, eq=False)
class Marking:
    """One painted stripe: its kind, a name, the stripe's centre polyline and its outline rings (even-odd)."""

    kind: MarkingKind
    name: str
    centre: np.ndarray  # (N, 2) world metres along the middle of the stripe
    closed: bool
    width: float
    rings: tuple[np.ndarray, ...]  # each (M, 2) world metres; painted = inside an odd number of rings
    colour: str = "white"  # one of MARKING_COLOURS


def solid_line(track: Centreline, offset: float, width: float, name: str) -> Marking:
    """A closed solid stripe of the given width centred at lateral offset (positive = left) of the track."""
    rings = (track.offset_points(offset + width / 2), track.offset_points(offset - width / 2))
    return Marking(MarkingKind.SOLID, name, track.offset_points(offset), True, width, rings)


def dash_intervals(length: float, dash: float, gap: float) -> np.ndarray:
    """(K, 2) start/end arc lengths of dashes tiling a closed loop evenly (the period is stretched to fit)."""
    k = max(1, round(length / (dash + gap)))
    period = length / k
    starts = np.arange(k) * period
    return np.column_stack([starts, starts + min(dash, period)])


def dashed_line(track: Centreline, road: RoadSpec, rng: np.random.Generator | None) -> list[Marking]:
    """The dashes of the centre line; each is dropped with probability road.dash_drop (drawn from rng)."""
    intervals = dash_intervals(track.length, road.dash_length, road.gap_length)
    keep = np.ones(len(intervals), dtype=bool)
    if road.dash_drop > 0:
        if rng is None:
            raise ValueError("dash_drop > 0 needs a random generator")
        keep = rng.random(len(intervals)) >= road.dash_drop
    out: list[Marking] = []
    step = min(track.spacing, road.dash_length / 8)
    for k, (s0, s1) in enumerate(intervals):
        if not keep[k]:
            continue
        s = np.linspace(s0, s1, max(2, int(np.ceil((s1 - s0) / step)) + 1))
        xy, h = track.at(s)
        n = np.column_stack([-np.sin(h), np.cos(h)]) * (road.dash_width / 2)
        ring = np.vstack([xy + n, (xy - n)[::-1]])
        out.append(Marking(MarkingKind.DASHED, f"centre_dash_{k:03d}", xy, False, road.dash_width, (ring,), road.centre_colour))
    return out


def road_markings(track: Centreline, road: RoadSpec, rng: np.random.Generator | None = None) -> list[Marking]:
    """All markings of the two-lane road: left (inner) and right (outer) solid lines and the centre dashes."""
    return [
        solid_line(track, road.lane_width, road.line_width, "solid_left"),
        solid_line(track, -road.lane_width, road.line_width, "solid_right"),
        *dashed_line(track, road, rng),
    ]
