"""The room around the track: an axis-aligned box of walls with a procedural texture (doors, shelves, furniture).

The onboard camera sees the walls above its horizon and beyond the floor; the drone map never does.
Wall texture coordinates: p = distance along the perimeter (counter-clockwise from the lower-left
corner, along the bottom wall first), z = height above the floor.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from lanebench.world.noise import fractal_field, smooth_field


@dataclass(frozen=True, eq=False)
class Room:
    """Wall box bounds (x_min, x_max, y_min, y_max), wall height and the unrolled wall texture (BGR uint8)."""

    bounds: tuple[float, float, float, float]
    height: float
    texture: np.ndarray  # rows = height from the top down, cols = perimeter coordinate
    resolution: float  # metres per texel

    @property
    def perimeter(self) -> float:
        """Length of the walls around the room."""
        x0, x1, y0, y1 = self.bounds
        return 2 * ((x1 - x0) + (y1 - y0))

    def perimeter_coordinate(self, x: np.ndarray, y: np.ndarray, wall: np.ndarray) -> np.ndarray:
        """p of wall points given which wall (0 bottom, 1 right, 2 top, 3 left) they lie on."""
        x0, x1, y0, y1 = self.bounds
        w, h = x1 - x0, y1 - y0
        return np.select(
            [wall == 0, wall == 1, wall == 2],
            [x - x0, w + (y - y0), w + h + (x1 - x)],
            default=2 * w + h + (y1 - y),
        )


def _rect(img: np.ndarray, res: float, p0: float, p1: float, z0: float, z1: float, bgr: tuple[float, ...]) -> None:
    """Fill the wall rectangle p0..p1 (metres along the perimeter) x z0..z1 (height) with a colour."""
    rows = img.shape[0]
    c0, c1 = int(p0 / res), int(p1 / res)
    r0, r1 = max(0, rows - int(z1 / res)), min(rows, rows - int(z0 / res))
    img[r0:r1, max(0, c0) : max(0, c1)] = bgr


def _muted(rng: np.random.Generator, lo: float, hi: float, saturation: float = 0.35) -> tuple[float, float, float]:
    """A random BGR colour pulled toward its grey (indoor objects are rarely saturated)."""
    c = rng.uniform(lo, hi, 3)
    g = c.mean()
    return tuple(float(v) for v in g + saturation * (c - g))


def paint_walls(perimeter: float, height: float, resolution: float, rng: np.random.Generator) -> np.ndarray:
    """Procedural wall texture: painted plaster, skirting, doors, shelves with objects, tables, radiators."""
    w, h = int(np.ceil(perimeter / resolution)), int(np.ceil(height / resolution))
    base = np.array([188.0, 196.0, 202.0]) + rng.normal(0, 6, 3)
    shade = 1.0 + 0.03 * fractal_field((h, w), (300.0, 60.0), (1.0, 0.4), rng)
    vertical = np.linspace(1.06, 0.9, h, dtype=np.float32)[:, None]
    img = np.clip(base[None, None, :] * (shade * vertical)[..., None], 0, 255).astype(np.float32)
    res = resolution
    p = 0.0
    while p < perimeter:
        kind = rng.choice(
            ["door", "shelf", "table", "radiator", "cabinet", "bare", "poster"], p=[0.12, 0.2, 0.15, 0.1, 0.15, 0.18, 0.1]
        )
        width = {
            "door": 0.9,
            "shelf": rng.uniform(0.8, 1.8),
            "table": rng.uniform(1.2, 2.0),
            "radiator": rng.uniform(0.8, 1.4),
            "cabinet": rng.uniform(0.5, 1.2),
            "bare": rng.uniform(0.4, 1.5),
            "poster": rng.uniform(0.5, 0.9),
        }[kind]
        q = p + width
        if kind == "door":
            _rect(img, res, p - 0.05, q + 0.05, 0, 2.15, (150, 150, 146))
            _rect(img, res, p, q, 0, 2.1, _muted(rng, 70, 150, 0.5))
            _rect(img, res, q - 0.15, q - 0.07, 1.0, 1.04, (170, 170, 175))
        elif kind in ("shelf", "cabinet"):
            top = rng.uniform(0.9, 2.0)
            frame = _muted(rng, 40, 130, 0.3)
            _rect(img, res, p, q, 0, top, frame)
            n_shelves = max(2, int(top / 0.4))
            for k in range(n_shelves):
                z0 = 0.05 + k * top / n_shelves
                _rect(img, res, p + 0.03, q - 0.03, z0 + 0.03, z0 + top / n_shelves - 0.02, tuple(0.55 * np.array(frame)))
                if kind == "shelf":
                    x = p + 0.05
                    while x < q - 0.1:
                        bw = rng.uniform(0.03, 0.25)
                        _rect(
                            img,
                            res,
                            x,
                            min(x + bw, q - 0.05),
                            z0 + 0.03,
                            z0 + rng.uniform(0.12, top / n_shelves - 0.05),
                            _muted(rng, 40, 200),
                        )
                        x += bw + rng.uniform(0.0, 0.08)
        elif kind == "table":
            top = rng.uniform(0.7, 0.78)
            _rect(img, res, p, q, 0, top - 0.03, tuple(0.6 * img[h - 10, int(p / res) % w]))
            _rect(img, res, p, q, top - 0.03, top, _muted(rng, 80, 170, 0.5))
            for leg in (p + 0.05, q - 0.09):
                _rect(img, res, leg, leg + 0.04, 0, top, (50, 50, 55))
            if rng.random() < 0.7:  # a chair or a bin under the table
                c = p + rng.uniform(0.2, width - 0.5)
                _rect(img, res, c, c + 0.4, 0.0, 0.45, _muted(rng, 20, 120))
        elif kind == "radiator":
            _rect(img, res, p, q, 0.15, 0.75, (214, 218, 220))
            for x in np.arange(p + 0.03, q - 0.02, 0.06):
                _rect(img, res, x, x + 0.015, 0.17, 0.73, (180, 184, 186))
        elif kind == "poster":
            _rect(img, res, p, q, 1.1, 1.1 + rng.uniform(0.5, 0.9), _muted(rng, 60, 230, 0.5))
        p = q + rng.uniform(0.05, 0.6)
    _rect(img, res, 0, perimeter, 0, 0.08, (70, 74, 80))  # skirting board
    img *= (1.0 + 0.015 * smooth_field((h, w), 6.0, rng))[..., None]
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    return np.clip(img, 0, 255).astype(np.uint8)


def make_room(
    bounds: tuple[float, float, float, float], rng: np.random.Generator, height: float = 2.6, resolution: float = 0.005
) -> Room:
    """A room whose walls stand on the given floor bounds, with its wall texture painted from rng."""
    x0, x1, y0, y1 = bounds
    perimeter = 2 * ((x1 - x0) + (y1 - y0))
    return Room(bounds, height, paint_walls(perimeter, height, resolution, rng), resolution)
