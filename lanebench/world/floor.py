"""The true floor as a high-resolution texture: concrete/linoleum, taped markings, flat clutter, contact shadows.

Both the onboard camera (ray casting) and the aerial map (downsampling plus aerial-only effects)
sample this one texture, so the two views show the same floor.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from lanebench.world.clutter import Clutter
from lanebench.world.markings import Marking
from lanebench.world.noise import fractal_field, smooth_field
from lanebench.world.raster import Grid, fill_rings, rasterise_markings


@dataclass(frozen=True)
class FloorStyle:
    """Look of the floor and of the tape."""

    base_bgr: tuple[float, float, float] = (108.0, 118.0, 128.0)  # grey with a brownish cast
    blotch_contrast: float = 0.10  # relative brightness std of the low-frequency blotches
    grain: float = 7.0  # std (grey levels) of the fine grain
    joint_spacing: float = 2.4  # metres between concrete joints (0 = none)
    n_stains: int = 14
    n_scuffs: int = 30
    tape_bgr: tuple[float, float, float] = (214.0, 222.0, 226.0)  # slightly off-white tape
    yellow_bgr: tuple[float, float, float] = (40.0, 190.0, 225.0)  # yellow tape or paint
    tape_wear: float = 0.06  # relative brightness std along the tape


def _darken_strokes(grid: Grid, rng: np.random.Generator, n: int, shade: np.ndarray) -> None:
    """Tyre scuffs: thin dark curved strokes at random places (multiplies shade in place)."""
    layer = np.zeros(grid.shape, np.uint8)
    x0, x1, y0, y1 = grid.extent
    for _ in range(n):
        c = rng.uniform([x0, y0], [x1, y1])
        a, length, bend = rng.uniform(0, np.pi), rng.uniform(0.2, 1.2), rng.normal(0, 0.6)
        t = np.linspace(-0.5, 0.5, 30)[:, None]
        pts = c + length * t * np.array([np.cos(a), np.sin(a)]) + bend * (t**2 - 0.08) * np.array([-np.sin(a), np.cos(a)])
        uv = np.round(grid.world_to_pixel(pts) * 16).astype(np.int32).reshape(-1, 1, 2)
        thick = max(1, int(rng.uniform(0.004, 0.02) / grid.resolution))
        cv2.polylines(layer, [uv], False, int(rng.uniform(40, 140)), thick, cv2.LINE_AA, shift=4)
    layer = cv2.GaussianBlur(layer, (0, 0), 1.5)
    shade *= 1.0 - 0.25 * layer.astype(np.float32) / 255.0


def _stains(grid: Grid, rng: np.random.Generator, n: int, shade: np.ndarray) -> None:
    """Large soft dark or light stains (multiplies shade in place)."""
    layer = np.zeros(grid.shape, np.float32)
    x0, x1, y0, y1 = grid.extent
    for _ in range(n):
        c = grid.world_to_pixel(rng.uniform([x0, y0], [x1, y1])[None])[0]
        ax = rng.uniform(0.05, 0.4, 2) / grid.resolution
        cv2.ellipse(
            layer,
            (int(c[0]), int(c[1])),
            (int(ax[0]), int(ax[1])),
            rng.uniform(0, 180),
            0,
            360,
            float(rng.choice([-1.0, 1.0]) * rng.uniform(0.04, 0.12)),
            -1,
        )
    layer = cv2.GaussianBlur(layer, (0, 0), 0.06 / grid.resolution)
    shade *= 1.0 + layer


def _joints(grid: Grid, spacing: float, rng: np.random.Generator, shade: np.ndarray) -> None:
    """Straight concrete joints on a grid (thin dark lines, multiplies shade in place)."""
    if spacing <= 0:
        return
    layer = np.zeros(grid.shape, np.uint8)
    x0, x1, y0, y1 = grid.extent
    off = rng.uniform(0, spacing, 2)
    for x in np.arange(x0 + off[0], x1, spacing):
        uv = grid.world_to_pixel(np.array([[x, y0], [x, y1]]))
        cv2.line(layer, tuple(np.round(uv[0]).astype(int)), tuple(np.round(uv[1]).astype(int)), 255, 1, cv2.LINE_AA)
    for y in np.arange(y0 + off[1], y1, spacing):
        uv = grid.world_to_pixel(np.array([[x0, y], [x1, y]]))
        cv2.line(layer, tuple(np.round(uv[0]).astype(int)), tuple(np.round(uv[1]).astype(int)), 255, 1, cv2.LINE_AA)
    shade *= 1.0 - 0.3 * layer.astype(np.float32) / 255.0


def paint_floor(grid: Grid, style: FloorStyle, rng: np.random.Generator) -> np.ndarray:
    """Bare floor (float32 BGR, 0..255) over the grid: blotches, colour drift, grain, speckles, stains, scuffs, joints."""
    shape = grid.shape
    px = 1.0 / grid.resolution  # pixels per metre
    shade = 1.0 + style.blotch_contrast * fractal_field(shape, (1.5 * px, 0.45 * px, 0.12 * px), (0.7, 0.5, 0.3), rng)
    _stains(grid, rng, style.n_stains, shade)
    _darken_strokes(grid, rng, style.n_scuffs, shade)
    _joints(grid, style.joint_spacing, rng, shade)
    img = np.empty((*shape, 3), np.float32)
    warm = 0.03 * smooth_field(shape, 0.8 * px, rng)
    base = np.asarray(style.base_bgr, np.float32)
    for c, tint in enumerate((-1.0, 0.0, 1.0)):
        img[..., c] = base[c] * shade * (1.0 + tint * warm)
    grain = rng.standard_normal(shape, dtype=np.float32) * np.float32(style.grain)
    grain = cv2.GaussianBlur(grain, (0, 0), 0.6) * np.float32(1.6)
    img += grain[..., None]
    n_speck = int(grid.width * grid.height * 0.002)
    rows, cols = rng.integers(0, grid.height, n_speck), rng.integers(0, grid.width, n_speck)
    img[rows, cols] += rng.normal(0, 25, n_speck).astype(np.float32)[:, None]
    return img


def contact_shadows(grid: Grid, clutter: Clutter, img: np.ndarray) -> None:
    """Soft ambient-occlusion darkening around boxes standing on the floor (in place)."""
    layer = np.zeros(grid.shape, np.uint8)
    for b in clutter.boxes:
        res = fill_rings(grid, [b.footprint()])
        if res is not None:
            patch, (c0, r0) = res
            view = layer[r0 : r0 + patch.shape[0], c0 : c0 + patch.shape[1]]
            np.maximum(view, patch, out=view)
    soft = cv2.GaussianBlur(layer, (0, 0), 0.05 / grid.resolution).astype(np.float32) / 255.0
    img *= (1.0 - 0.45 * np.clip(1.6 * soft, 0, 1))[..., None]


@dataclass(frozen=True, eq=False)
class Tape:
    """The taped markings over the grid: antialiased coverage, worn tape colour and the exact label raster (0/1/2)."""

    alpha: np.ndarray  # (H, W) float32 0..1
    colour: np.ndarray  # (H, W, 3) float32
    labels: np.ndarray  # (H, W) uint8


def tape_layer(grid: Grid, markings: list[Marking], style: FloorStyle, rng: np.random.Generator) -> Tape:
    """Rasterise the tape (independent of the floor under it, so it can be made while the floor is painted)."""
    cover, _ = rasterise_markings(markings, grid, antialias=True)
    wear = 1.0 + style.tape_wear * fractal_field(grid.shape, (0.5 / grid.resolution, 0.05 / grid.resolution), (0.7, 0.5), rng)
    tape = np.asarray(style.tape_bgr, np.float32)[None, None, :] * wear[..., None]
    yellow = [m for m in markings if m.colour == "yellow"]
    if yellow:  # a white-only world skips this: its bytes stay those of the white-only generator
        share = rasterise_markings(yellow, grid, antialias=True)[0].astype(np.float32)[..., None] / 255.0
        tape += share * (np.asarray(style.yellow_bgr, np.float32) - np.asarray(style.tape_bgr, np.float32)) * wear[..., None]
    _, exact = rasterise_markings(markings, grid, antialias=False)
    return Tape(cover.astype(np.float32) / 255.0, tape, exact)


def paint_tape(tape: Tape, img: np.ndarray) -> None:
    """Blend the antialiased tape into the floor image (in place)."""
    img *= (1.0 - tape.alpha)[..., None]
    img += tape.alpha[..., None] * tape.colour


def paint_cables(grid: Grid, clutter: Clutter, img: np.ndarray) -> None:
    """Draw flat white pipes and cables with a soft shadow and a rounded highlight (in place)."""
    for cab in clutter.cables:
        width_px = max(1, round(cab.width / grid.resolution))
        uv = grid.world_to_pixel(cab.points)
        pad = width_px + 12
        c0, r0 = np.maximum(np.floor(uv.min(axis=0)).astype(int) - pad, 0)
        c1, r1 = np.minimum(np.ceil(uv.max(axis=0)).astype(int) + pad, [grid.width, grid.height])
        if c1 <= c0 or r1 <= r0:
            continue
        pts = np.round((uv - [c0, r0]) * 16).astype(np.int32).reshape(-1, 1, 2)
        shape = (r1 - r0, c1 - c0)
        view = img[r0:r1, c0:c1]
        shadow = np.zeros(shape, np.uint8)
        cv2.polylines(shadow, [pts + 2 * 16], False, 255, width_px + 2, cv2.LINE_AA, shift=4)
        view *= (1.0 - 0.3 * cv2.GaussianBlur(shadow, (0, 0), 2.0).astype(np.float32) / 255.0)[..., None]
        body = np.zeros(shape, np.uint8)
        cv2.polylines(body, [pts], False, 255, width_px, cv2.LINE_AA, shift=4)
        core = np.zeros(shape, np.uint8)
        cv2.polylines(core, [pts], False, 255, max(1, width_px // 3), cv2.LINE_AA, shift=4)
        a = body.astype(np.float32)[..., None] / 255.0
        colour = np.asarray(cab.bgr, np.float32) * (0.82 + 0.18 * core.astype(np.float32)[..., None] / 255.0)
        view *= 1.0 - a
        view += a * colour
