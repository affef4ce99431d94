"""The drone orthomosaic (map.png) of the track and its exact marking truth on the same grid.

The image is the true floor texture resampled to the map resolution, plus what only the aerial
capture shows: box tops, an illumination gradient, orthomosaic patch seams, specular glare blobs
that saturate toward white (also over the tape, as in the paper), blur and JPEG softness.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from lanebench.world.noise import smooth_field
from lanebench.world.raster import Grid, fill_rings, rasterise_markings
from lanebench.world.scene import World

_HALO = 3.0  # halo width relative to the glare core


@dataclass(frozen=True)
class AerialStyle:
    """Resolution, coverage and degradations of the aerial map (strengths of 0 switch an effect off)."""

    resolution: float = 0.005  # metres per pixel
    margin: float = 0.6  # metres of floor around the outer paint edge
    n_glare: int = 7  # specular glare blobs (about half of them over the road)
    glare_strength: float = 1.0
    illumination_gradient: float = 0.25  # relative brightness change across the map
    mosaic_patches: float = 0.04  # std of per-photo gain differences in the mosaic
    blur_sigma: float = 0.6  # pixels
    jpeg_quality: int = 82  # 0 = no JPEG round trip


@dataclass(frozen=True)
class Glare:
    """One specular highlight: centre (world m), Gaussian sigmas along / across its axis (m), axis angle, peak."""

    x: float
    y: float
    sigma_major: float
    sigma_minor: float
    angle: float
    peak: float  # > 1 saturates the core to white


@dataclass(frozen=True, eq=False)
class AerialMap:
    """The rendered map image with exact truth on the same grid (origin = lower-left corner)."""

    image: np.ndarray  # BGR uint8
    markings: np.ndarray  # uint8 0/255 true marking mask
    labels: np.ndarray  # uint8 0 none / 1 solid / 2 dashed
    grid: Grid
    glare: tuple[Glare, ...]


def map_grid(world: World, style: AerialStyle) -> Grid:
    """The map grid: the track's outer paint edge plus the margin, at the map resolution."""
    return Grid.covering(world.track.bounds(world.road.half_width + style.margin), style.resolution)


def resample_floor(world: World, grid: Grid) -> np.ndarray:
    """The true floor (float32 BGR) resampled onto grid with area-like prefiltering."""
    ground = world.ground
    ratio = grid.resolution / ground.grid.resolution
    k = int(np.clip(np.floor(np.log2(max(ratio, 1.0))), 0, len(ground.levels) - 1))
    src = ground.levels[k]
    g0 = ground.grid
    src_grid = Grid(g0.origin, g0.resolution * 2**k, g0.width // 2**k, g0.height // 2**k)
    rest = grid.resolution / src_grid.resolution
    if rest > 1.01:
        src = cv2.GaussianBlur(src, (0, 0), 0.45 * np.sqrt(rest**2 - 1))
    m = grid.affine_from(src_grid)
    out = cv2.warpAffine(
        src, m, (grid.width, grid.height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REFLECT
    )
    return out.astype(np.float32)


def _box_tops(world: World, grid: Grid, img: np.ndarray, rng: np.random.Generator) -> None:
    """Paint the white tops of boxes and of the wall strip as seen from above (in place)."""
    for b in world.clutter.boxes:
        res = fill_rings(grid, [b.footprint()], antialias=True)
        if res is None:
            continue
        patch, (c0, r0) = res
        h, w = patch.shape
        a = (patch.astype(np.float32) / 255.0)[..., None]
        edge = cv2.erode(patch, np.ones((3, 3), np.uint8)).astype(np.float32)[..., None] / 255.0
        top = np.asarray(b.bgr, np.float32) * (0.97 + 0.03 * rng.standard_normal((h, w, 1)).astype(np.float32))
        top = top * (0.85 + 0.15 * edge)  # slightly darker rim where the sides fall away
        view = img[r0 : r0 + h, c0 : c0 + w]
        view *= 1.0 - a
        view += a * top


def _illumination(grid: Grid, style: AerialStyle, rng: np.random.Generator) -> np.ndarray:
    """(H, W, 1) gain: a linear gradient in a random direction, a broad fall-off, and feathered mosaic patches."""
    h, w = grid.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    xx, yy = xx / max(w - 1, 1) - 0.5, yy / max(h - 1, 1) - 0.5
    a = rng.uniform(0, 2 * np.pi)
    gain = 1.0 + style.illumination_gradient * (np.cos(a) * xx + np.sin(a) * yy)
    c = rng.uniform(-0.25, 0.25, 2)
    gain *= 1.0 - 0.3 * style.illumination_gradient * ((xx - c[0]) ** 2 + (yy - c[1]) ** 2)
    if style.mosaic_patches > 0:
        seeds = rng.uniform(-0.5, 0.5, (8, 2))
        d = (xx[..., None] - seeds[:, 0]) ** 2 + (yy[..., None] - seeds[:, 1]) ** 2
        patch_gain = (1.0 + style.mosaic_patches * rng.standard_normal(8)).astype(np.float32)[np.argmin(d, axis=2)]
        gain *= cv2.GaussianBlur(patch_gain, (0, 0), 4.0)
    return gain.astype(np.float32)[..., None]


def _place_glare(world: World, grid: Grid, style: AerialStyle, rng: np.random.Generator) -> tuple[Glare, ...]:
    """Glare blobs: about half centred on the road (over the tape), the rest anywhere on the map."""
    out = []
    x0, x1, y0, y1 = grid.extent
    for i in range(style.n_glare):
        if i % 2 == 0:
            s = rng.uniform(0, world.track.length)
            xy, _ = world.track.at(s)
            centre = xy[0] + rng.uniform(-1, 1) * world.road.lane_width * rng.normal(0, 1, 2).clip(-1.2, 1.2)
        else:
            centre = rng.uniform([x0, y0], [x1, y1])
        if rng.random() < 0.3:  # reflection of a tube light: a long thin streak
            major, minor, peak = rng.uniform(0.25, 0.5), rng.uniform(0.02, 0.045), rng.uniform(1.0, 1.8)
        else:
            major = rng.uniform(0.06, 0.22)
            minor, peak = major * rng.uniform(0.5, 1.0), rng.uniform(1.2, 2.4)
        out.append(Glare(float(centre[0]), float(centre[1]), major, minor, rng.uniform(0, np.pi), peak))
    return tuple(out)


def _apply_glare(grid: Grid, glare: tuple[Glare, ...], strength: float, img: np.ndarray) -> None:
    """Blend each blob toward white; cores with peak > 1 saturate (in place)."""
    for gl in glare:
        reach = 3.0 * _HALO * gl.sigma_major
        uv = grid.world_to_pixel(np.array([[gl.x - reach, gl.y + reach], [gl.x + reach, gl.y - reach]]))
        c0, r0 = np.maximum(np.floor(uv[0]).astype(int), 0)
        c1, r1 = np.minimum(np.ceil(uv[1]).astype(int) + 1, [grid.width, grid.height])
        if c1 <= c0 or r1 <= r0:
            continue
        cc, rr = np.meshgrid(np.arange(c0, c1), np.arange(r0, r1))
        xy = grid.pixel_to_world(cc.ravel(), rr.ravel())
        dx, dy = xy[:, 0] - gl.x, xy[:, 1] - gl.y
        ca, sa = np.cos(gl.angle), np.sin(gl.angle)
        q = ((ca * dx + sa * dy) / gl.sigma_major) ** 2 + ((-sa * dx + ca * dy) / gl.sigma_minor) ** 2
        a = strength * (gl.peak * np.exp(-0.5 * q) + 0.2 * np.exp(-0.5 * q / _HALO**2))  # core plus a faint wide halo
        a = np.clip(a, 0, 1).astype(np.float32).reshape(r1 - r0, c1 - c0, 1)
        view = img[r0:r1, c0:c1]
        view += (np.float32(255.0) - view).clip(0, None) * a


def render_aerial(world: World, style: AerialStyle, rng: np.random.Generator) -> AerialMap:
    """Render map.png and its exact truth (marking mask and solid/dashed labels) on the map grid."""
    grid = map_grid(world, style)
    img = resample_floor(world, grid)
    _box_tops(world, grid, img, rng)
    img *= _illumination(grid, style, rng)
    img *= (1.0 + 0.015 * smooth_field(grid.shape, 3.0, rng))[..., None]  # photo noise after stitching
    glare = _place_glare(world, grid, style, rng) if style.glare_strength > 0 else ()
    _apply_glare(grid, glare, style.glare_strength, img)
    if style.blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), style.blur_sigma)
    out = np.clip(img + 0.5, 0, 255).astype(np.uint8)
    if style.jpeg_quality > 0:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(style.jpeg_quality)])
        if ok:
            out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    cover, labels = rasterise_markings(world.markings, grid)
    return AerialMap(out, cover, labels, grid, glare)
