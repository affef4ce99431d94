"""Named closed track layouts (1:10 road in a 6-10 m room, Duckietown tile loops) as centrelines resampled by arc length.

Every layout runs counter-clockwise in the world frame (x right, y up) and starts (s = 0) at
the middle of its bottom side heading +x, so the right-hand lane is the outer one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

DEFAULT_SPACING = 0.01  # metres between centreline samples (of the unscaled layout)
DUCKIETOWN_TILE = 0.585  # metres: the road tiles the tile layouts are made of (the Duckietown specification)


@dataclass(frozen=True, eq=False)
class Centreline:
    """A closed polyline sampled uniformly by arc length: positions, headings, curvature, cumulative s."""

    name: str
    xy: np.ndarray  # (N, 2) world metres; the last sample does not repeat the first
    heading: np.ndarray  # (N,) radians, unwrapped (grows by 2π over a counter-clockwise lap)
    curvature: np.ndarray  # (N,) 1/m, positive where the track turns left
    s: np.ndarray  # (N,) arc length from the start, s[0] = 0
    length: float  # total arc length of the closed loop

    @property
    def spacing(self) -> float:
        """Arc length between consecutive samples."""
        return self.length / len(self.s)

    @property
    def normals(self) -> np.ndarray:
        """(N, 2) unit left normals (pointing to the inside of a counter-clockwise loop)."""
        return np.column_stack([-np.sin(self.heading), np.cos(self.heading)])

    def at(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated (M, 2) positions and (M,) unwrapped headings at arc lengths s (wrapped to the loop)."""
        s = np.atleast_1d(np.asarray(s, dtype=np.float64))
        laps, rem = np.divmod(s, self.length)
        ss = np.append(self.s, self.length)
        x = np.interp(rem, ss, np.append(self.xy[:, 0], self.xy[0, 0]))
        y = np.interp(rem, ss, np.append(self.xy[:, 1], self.xy[0, 1]))
        h = np.interp(rem, ss, np.append(self.heading, self.heading[0] + 2 * np.pi * self.turns))
        return np.column_stack([x, y]), h + 2 * np.pi * self.turns * laps

    @property
    def turns(self) -> int:
        """Net number of left turns over one lap (+1 for a counter-clockwise simple loop)."""
        closing = np.angle(np.exp(1j * (self.heading[0] - self.heading[-1])))
        return round((self.heading[-1] - self.heading[0] + closing) / (2 * np.pi))

    def offset_points(self, d: float) -> np.ndarray:
        """(N, 2) points at signed lateral offset d (positive = left) of every sample."""
        return self.xy + d * self.normals

    def offset(self, d: float, spacing: float | None = None) -> Centreline:
        """The parallel closed curve at lateral offset d (positive = left), resampled by its own arc length."""
        if np.any(1.0 - d * self.curvature <= 0.05):
            raise ValueError(f"offset {d} m folds the curve: minimum radius is {1 / np.abs(self.curvature).max():.3f} m")
        return resample_closed(self.offset_points(d), spacing or self.spacing, f"{self.name}@{d:+.3f}")

    def bounds(self, pad: float = 0.0) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the samples grown by pad metres."""
        lo, hi = self.xy.min(axis=0) - pad, self.xy.max(axis=0) + pad
        return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def resample_closed(points: np.ndarray, spacing: float, name: str = "track") -> Centreline:
    """Resample a dense closed polyline uniformly by arc length and derive heading and curvature."""
    pts = np.asarray(points, dtype=np.float64)
    seg = np.linalg.norm(np.diff(pts, axis=0, append=pts[:1]), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(cum[-1])
    n = max(8, round(length / spacing))
    s = np.arange(n) * (length / n)
    closed = np.vstack([pts, pts[:1]])
    xy = np.column_stack([np.interp(s, cum, closed[:, 0]), np.interp(s, cum, closed[:, 1])])
    d = np.roll(xy, -1, axis=0) - np.roll(xy, 1, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    dh = np.angle(np.exp(1j * (np.roll(heading, -1) - np.roll(heading, 1))))
    curvature = dh / (2.0 * length / n)
    return Centreline(name, xy, heading, curvature, s, length)


def _stadium(straight: float, radius: float, m: int = 4000) -> np.ndarray:
    """Dense points of a stadium (two straights joined by half circles), counter-clockwise."""
    return _rounded_rectangle(straight + 2 * radius, 2 * radius, radius, m)


def _rounded_rectangle(width: float, height: float, radius: float, m: int = 4000) -> np.ndarray:
    """Dense points of a rounded rectangle centred at the origin, counter-clockwise from the bottom middle."""
    ax, ay = width / 2 - radius, height / 2 - radius
    corners = [(ax, -ay, -np.pi / 2), (ax, ay, 0.0), (-ax, ay, np.pi / 2), (-ax, -ay, np.pi)]
    perimeter = 4 * (ax + ay) + 2 * np.pi * radius
    pts: list[np.ndarray] = []
    start = np.array([0.0, -height / 2])
    for cx, cy, a0 in corners:
        # straight leading into the corner, then the quarter arc
        end = np.array([cx + radius * np.cos(a0), cy + radius * np.sin(a0)])
        k = max(2, int(m * np.linalg.norm(end - start) / perimeter))
        pts.append(start + np.linspace(0, 1, k, endpoint=False)[:, None] * (end - start))
        ka = max(8, int(m * radius * np.pi / 2 / perimeter))
        a = a0 + np.linspace(0, np.pi / 2, ka, endpoint=False)
        pts.append(np.column_stack([cx + radius * np.cos(a), cy + radius * np.sin(a)]))
        start = np.array([cx + radius * np.cos(a0 + np.pi / 2), cy + radius * np.sin(a0 + np.pi / 2)])
    end = np.array([0.0, -height / 2])
    k = max(2, int(m * np.linalg.norm(end - start) / perimeter))
    pts.append(start + np.linspace(0, 1, k, endpoint=False)[:, None] * (end - start))
    return np.vstack(pts)


def _kidney(m: int = 4000) -> np.ndarray:
    """Dense points of a bean (stretched dimpled limaçon): convex except one concave bay on the top side."""
    t = np.linspace(-np.pi / 2, 3 * np.pi / 2, m, endpoint=False)
    r = 1.5 - 1.0 * np.sin(t)  # r = a - b sin t with b < a < 2b: the dimple faces +y
    x, y = 1.5 * r * np.cos(t), r * np.sin(t)
    y = y - 0.5 * (y.max() + y.min())
    start = int(np.argmin(np.abs(t + np.pi / 2)))
    return np.roll(np.column_stack([x, y]), -start, axis=0)


def _trefoil(m: int = 4000) -> np.ndarray:
    """Dense points of a three-lobed loop (r = 1.8 + 0.25 sin 3t, stretched in x): left and right bends in turn."""
    t = np.linspace(-np.pi / 2, 3 * np.pi / 2, m, endpoint=False)
    r = 1.8 + 0.25 * np.sin(3 * t)
    return np.column_stack([1.35 * r * np.cos(t), r * np.sin(t)])


def _teardrop(m: int = 4000) -> np.ndarray:
    """Dense points of a convex egg (limaçon r = 1.6 + 0.6 cos t, stretched in x): a wide bend, a tight one."""
    a, b = 1.6, 0.6
    # start at the bottom, where dy/dt = a cos t + b cos 2t = 0 and the tangent runs along +x
    bottom = -np.arccos((-a + np.sqrt(a**2 + 8 * b**2)) / (4 * b))
    t = bottom + np.linspace(0.0, 2 * np.pi, m, endpoint=False)
    r = a + b * np.cos(t)
    x, y = 1.4 * r * np.cos(t), r * np.sin(t)
    return np.column_stack([x - x[0], y])


LAYOUTS: dict[str, Callable[[], np.ndarray]] = {
    "oval": lambda: _stadium(straight=3.0, radius=1.1),
    "kidney": _kidney,
    "rectangle": lambda: _rounded_rectangle(width=5.0, height=3.2, radius=0.8),
    "trefoil": _trefoil,  # added after the robust tracker was developed: its check of generalisation
    "teardrop": _teardrop,  # added after the measured mount prior was developed: that check's unseen track
    # loops of Duckietown road tiles: the centreline runs through the tile centres, each curve tile turns by a
    # quarter circle of half a tile's radius (a loop of a x b tiles spans (a - 1) x (b - 1) tiles)
    "tiles4x3": lambda: _rounded_rectangle(3 * DUCKIETOWN_TILE, 2 * DUCKIETOWN_TILE, DUCKIETOWN_TILE / 2),
    "tiles6x3": lambda: _rounded_rectangle(5 * DUCKIETOWN_TILE, 2 * DUCKIETOWN_TILE, DUCKIETOWN_TILE / 2),
}
TRACK_NAMES: tuple[str, ...] = tuple(LAYOUTS)


def make_track(name: str, spacing: float = DEFAULT_SPACING, scale: float = 1.0) -> Centreline:
    """The named layout's centreline (see TRACK_NAMES) enlarged `scale` times (a full-size road: the 1:10 layout
    times ten), counter-clockwise, starting bottom-middle heading +x; samples `spacing` x `scale` apart."""
    if name not in LAYOUTS:
        raise ValueError(f"unknown track {name!r}; choose one of {', '.join(TRACK_NAMES)}")
    if scale == 1.0:
        return resample_closed(LAYOUTS[name](), spacing, name)
    return resample_closed(LAYOUTS[name]() * scale, spacing * scale, name)
