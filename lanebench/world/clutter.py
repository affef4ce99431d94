"""White non-marking structures placed a little outside the road: boxes, a low wall strip, a pipe and a cable.

These are the confusers of the paper: white like the tape, near the track, but not lane markings.
Boxes and the wall strip are solid (3-D) for the onboard camera; pipe and cable lie flat on the floor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from lanebench.world.markings import RoadSpec
from lanebench.world.track import Centreline


@dataclass(frozen=True)
class Box:
    """An upright box standing on the floor: centre (x, y), footprint (length along yaw, width), height."""

    x: float
    y: float
    yaw: float
    length: float
    width: float
    height: float
    bgr: tuple[float, float, float] = (232.0, 236.0, 238.0)

    def footprint(self) -> np.ndarray:
        """(4, 2) world corners of the footprint, counter-clockwise."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        hx, hy = self.length / 2, self.width / 2
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        return local @ np.array([[c, s], [-s, c]]) + np.array([self.x, self.y])


@dataclass(frozen=True, eq=False)
class Cable:
    """A flat white pipe or cable lying on the floor along a world polyline."""

    points: np.ndarray  # (N, 2) world metres
    width: float
    bgr: tuple[float, float, float] = (222.0, 228.0, 230.0)


@dataclass(frozen=True, eq=False)
class Clutter:
    """Everything white near the road that is not a marking."""

    boxes: list[Box] = field(default_factory=list)
    cables: list[Cable] = field(default_factory=list)


@dataclass(frozen=True)
class ClutterSpec:
    """How much white clutter to place and how close to the road it may come (metres beyond the outer paint edge)."""

    n_boxes: int = 4
    wall_strip: bool = True
    pipe: bool = True
    cable: bool = True
    min_clearance: float = 0.08
    max_clearance: float = 0.45


class _Placer:
    """Rejection sampling of footprints that keep clear of the road and of each other."""

    def __init__(self, track: Centreline, road: RoadSpec, spec: ClutterSpec, rng: np.random.Generator) -> None:
        self.track, self.road, self.spec, self.rng = track, road, spec, rng
        self.tree = cKDTree(track.xy)
        self.taken: list[np.ndarray] = []

    def road_distance(self, pts: np.ndarray) -> np.ndarray:
        """Distance of points beyond the outer paint edge (negative = on the road)."""
        d, _ = self.tree.query(pts)
        return d - self.road.half_width

    def take(self, outline: np.ndarray, min_clearance: float) -> bool:
        """Reserve a polyline outline if it keeps min_clearance from the road and 0.15 m from earlier items."""
        pts = _densify(outline)
        if np.any(self.road_distance(pts) < min_clearance):
            return False
        if any(np.min(np.linalg.norm(t[:, None, :] - pts[None, :, :], axis=2)) <= 0.15 for t in self.taken):
            return False
        self.taken.append(pts)
        return True

    def side_point(self, s: float, clearance: float, side: float) -> tuple[np.ndarray, float]:
        """World point at clearance beyond the paint edge on side +1 (inside) or -1 (outside), and the heading there."""
        xy, h = self.track.at(s)
        n = np.array([-np.sin(h[0]), np.cos(h[0])])
        return xy[0] + side * (self.road.half_width + clearance) * n, float(h[0])


def _densify(pts: np.ndarray, step: float = 0.01) -> np.ndarray:
    """Resample a polyline every `step` metres (for distance checks)."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.linspace(0, cum[-1], max(2, int(cum[-1] / step)))
    return np.column_stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])])


def place_clutter(track: Centreline, road: RoadSpec, spec: ClutterSpec, rng: np.random.Generator) -> Clutter:
    """Place boxes, a wall strip, a pipe and a cable near (never on) the road, deterministically from rng."""
    p = _Placer(track, road, spec, rng)
    boxes: list[Box] = []
    cables: list[Cable] = []
    lo, hi = spec.min_clearance, spec.max_clearance
    if spec.wall_strip:
        # a long thin low white wall along the straightest stretch, outside the track
        s_flat = float(track.s[np.argmin(np.convolve(np.abs(track.curvature), np.ones(101) / 101, mode="same"))])
        for _ in range(50):
            length, thick = rng.uniform(1.2, 2.0), 0.05
            centre, h = p.side_point(s_flat + rng.uniform(-0.5, 0.5), rng.uniform(lo + 0.1, hi) + thick / 2, -1.0)
            b = Box(float(centre[0]), float(centre[1]), h, length, thick, rng.uniform(0.2, 0.3), (240.0, 241.0, 238.0))
            if p.take(np.vstack([b.footprint(), b.footprint()[:1]]), lo):
                boxes.append(b)
                break
    for _ in range(spec.n_boxes):
        for _ in range(100):
            side = 1.0 if rng.random() < 0.4 else -1.0
            size = rng.uniform(0.18, 0.42, 2)
            centre, h = p.side_point(rng.uniform(0, track.length), rng.uniform(lo, hi) + size.max() / 2, side)
            b = Box(float(centre[0]), float(centre[1]), h + rng.normal(0, 0.3), *size.tolist(), rng.uniform(0.12, 0.35))
            if p.take(np.vstack([b.footprint(), b.footprint()[:1]]), lo):
                boxes.append(b)
                break
    for make, width in ((spec.pipe, 0.03), (spec.cable, 0.009)):
        if not make:
            continue
        for _ in range(100):
            s0, span = rng.uniform(0, track.length), rng.uniform(1.5, 3.0)
            s = np.linspace(s0, s0 + span, 60)
            base = rng.uniform(lo + 0.02, hi) + width / 2
            wiggle = 0.05 * np.sin(np.linspace(0, rng.uniform(2, 6), len(s)) + rng.uniform(0, 6.3))
            xy, hh = track.at(s)
            n = np.column_stack([-np.sin(hh), np.cos(hh)])
            side = 1.0 if rng.random() < 0.5 else -1.0
            pts = xy + side * (road.half_width + base + np.abs(wiggle))[:, None] * n
            # the cable bends away from the road at one end (towards a wall socket) in a smooth quarter turn
            radius, a = rng.uniform(0.15, 0.3), np.linspace(0, np.pi / 2, 12)[1:, None]
            tangent = np.array([np.cos(hh[-1]), np.sin(hh[-1])])
            bend = pts[-1] + radius * np.sin(a) * tangent + side * radius * (1 - np.cos(a)) * n[-1]
            run = bend[-1] + side * n[-1] * np.linspace(0, rng.uniform(0.2, 0.6), 8)[1:, None]
            pts = np.vstack([pts, bend, run])
            if p.take(pts, lo):
                cables.append(Cable(pts, width))
                break
    return Clutter(boxes, cables)
