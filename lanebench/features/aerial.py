"""Aerial-map lane features: glare suppression, white (and, when asked, yellow) extraction, white-structure removal,
and the marking pixels as a world-metre point cloud (map.yaml conventions).

Reflections are suppressed by measuring contrast against the local background (which
contains the glare), so tape under a partial reflection survives; saturated cores, where
the map shows nothing, are masked out and reported.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from lanebench.errors import require
from lanebench.features.segment import (
    WhiteSegmentation,
    component_shapes,
    disc_filter,
    marking_masks,
    remove_small_clusters,
    remove_wide_strokes,
    typical_width_px,
    voxel_downsample,
    wide_strokes,
)
from lanebench.lanemap import Colour, blocks, check_colours, in_order
from lanebench.recording import MapInfo


@dataclass(frozen=True)
class AerialSettings:
    """Knobs of the map extractor (metres unless noted)."""

    segmentation: WhiteSegmentation = field(default_factory=WhiteSegmentation)
    glare_level: float = 240.0  # local background at least this bright (0..255) is saturated glare
    glare_min_area: float = 0.002  # m²; smaller saturated regions are not treated as glare
    glare_dilate: float = 0.02  # grow glare regions by this much before suppressing
    unknown_margin: float = 0.05  # grow them again into "unknown" regions that onboard points skip
    voxel: float = 0.0
    colours: tuple[str, ...] = ("white",)  # marking colours extracted (extractor.classes)

    def validate(self) -> None:
        self.segmentation.validate("extractor.aerial")
        check_colours(self.colours, "extractor.classes")
        require(0 < self.glare_level <= 255, "extractor.aerial.glare_level", "must be in (0, 255]")
        require(self.voxel >= 0, "extractor.aerial.voxel", "must be >= 0")
        require(self.unknown_margin >= 0, "extractor.aerial.unknown_margin", "must be >= 0")


@dataclass
class UnknownRegions:
    """Parts of the map that show nothing (saturated glare): no evidence for or against a marking."""

    mask: np.ndarray  # bool, map raster
    info: MapInfo

    def covers(self, world_pts: np.ndarray) -> np.ndarray:
        """True for each Nx2 world point that falls in an unknown region (outside the map: False)."""
        uv = np.floor(self.info.world_to_pixel(world_pts) + 0.5).astype(np.int64)
        h, w = self.mask.shape
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        out = np.zeros(len(world_pts), bool)
        out[inside] = self.mask[uv[inside, 1], uv[inside, 0]]
        return out


@dataclass
class AerialFeatures:
    """The map's marking mask, the suppressed glare mask, the cloud in world metres, the unknown
    regions (glare grown by unknown_margin) where onboard points cannot be checked, and where the map cannot
    show a marking at all: those regions and the ones dropped as wider than a line (a marking crossing a
    light streak is lost there too)."""

    mask: np.ndarray
    glare: np.ndarray
    points: np.ndarray
    unknown: UnknownRegions
    unseen: np.ndarray  # bool, map raster: unknown or wider than a line
    yellow: np.ndarray | None = None  # 0/255 the yellow part of `mask` (None: white markings only were extracted)


def blinding_floor(cfg: AerialSettings) -> float:
    """The local background from which the map can show no marking: even paint at full scale (255) is not the
    contrast test's (1 + contrast_threshold) times brighter there. Below the saturated glare level such a
    floor still hides paint without saying so: Duckietown's glow at 200-212 hid 0.1 m of its white line, and
    the onboard points there, matching nothing, pulled the line's end (pitch and heading 3 degrees off
    together). `localizer.glare_from_contrast` (an option of the robust tracker and the particle filter, off by
    default: see the README's Any road scale) takes it as the glare level."""
    return 255.0 / (1.0 + cfg.segmentation.contrast_threshold)


def glare_mask(background: np.ndarray, resolution: float, cfg: AerialSettings) -> np.ndarray:
    """Saturated reflections (uint8 mask): there the map holds no information at all."""
    bright = (background >= cfg.glare_level).astype(np.uint8) * 255
    bright = remove_small_clusters(bright, int(cfg.glare_min_area / resolution**2))
    d = round(cfg.glare_dilate / resolution)
    if d > 0:
        bright = disc_filter(bright, 2 * d + 1, dilate=True)
    return bright


def _reach(cfg: AerialSettings, resolution: float) -> int:
    """Pixels from which a map pixel can influence another pixel's result: the sum of every stage's radius
    (valid-area erosion, background opening, glare clusters and growth, wide strokes, small clusters)."""
    line = cfg.segmentation.max_line_width / resolution
    return (
        2 * round(2 * line)
        + 2 * (max(3, round(2 * line) | 1) // 2)
        + int(cfg.glare_min_area / resolution**2)
        + round(cfg.glare_dilate / resolution)
        + 2 * int(np.ceil(line))
        + int(cfg.segmentation.min_cluster_area / resolution**2)
        + round(cfg.unknown_margin / resolution)
        + 4
    )


def _extract_window(
    map_bgr: np.ndarray, valid: np.ndarray | None, resolution: float, cfg: AerialSettings
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(marking mask, glare, unknown, wider than a line, yellow part of the mask) uint8 rasters of one window."""
    res = resolution
    inside = np.ones(map_bgr.shape[:2], bool) if valid is None else valid
    if valid is not None:  # the map's edge is no marking: keep markings one background disc away from it
        k = 2 * round(2 * cfg.segmentation.max_line_width / res) + 1
        inside = disc_filter(valid.astype(np.uint8), k, dilate=False) > 0
    mask, yellow, background = _markings(map_bgr, inside, res, cfg)
    glare = glare_mask(background, res, cfg)
    if valid is not None:
        glare = np.where(valid, glare, 255).astype(np.uint8)
    mask[glare > 0] = 0
    wide = wide_strokes(mask, cfg.segmentation.max_line_width / res)
    mask[wide] = 0
    mask = remove_small_clusters(mask, int(cfg.segmentation.min_cluster_area / res**2))
    m = round(cfg.unknown_margin / res)
    unknown = disc_filter(glare, 2 * m + 1, dilate=True) if m > 0 and glare.any() else glare
    yellow = np.zeros_like(mask) if yellow is None else cv2.bitwise_and(yellow, mask)
    return mask, glare, unknown, wide.astype(np.uint8) * 255, yellow


WindowReader = Callable[[int, int, int, int], tuple[np.ndarray, np.ndarray | None]]  # rows a:b, cols c:d -> (BGR, valid)


def extract_aerial(
    map_bgr: np.ndarray, info: MapInfo, cfg: AerialSettings, valid: np.ndarray | None = None, block: int = 2048
) -> AerialFeatures:
    """Marking cloud of an aerial orthomosaic; pixels outside `valid` (GeoTIFF nodata / alpha) are unknown."""

    def window(r0: int, r1: int, c0: int, c1: int) -> tuple[np.ndarray, np.ndarray | None]:
        return map_bgr[r0:r1, c0:c1], None if valid is None else valid[r0:r1, c0:c1]

    return extract_aerial_windows(window, info, cfg, block)


def extract_aerial_windows(window: WindowReader, info: MapInfo, cfg: AerialSettings, block: int = 2048) -> AerialFeatures:
    """`extract_aerial` of a map read window by window (a tiled GeoTIFF: the whole image never sits in memory).

    The map is processed in `block` x `block` windows grown by every stage's reach (`_reach`), so the
    temporaries scale with a block, not the map, and the result is the same as over the whole image."""
    cfg.validate()
    h, w = info.height, info.width
    halo = _reach(cfg, info.resolution)
    # zeros the OS maps on first write: the rasters' empty rows (most of a large map's glare and unknown rasters)
    # are never written, so they take no memory
    mask, glare, yellow = (np.zeros((h, w), np.uint8) for _ in range(3))
    unknown, unseen = (np.zeros((h, w), bool) for _ in range(2))
    grid = list(blocks((h, w), block, halo))
    read = (window(wr.start, wr.stop, wc.start, wc.stop) for wr, wc, _, _ in grid)
    found = in_order(lambda win: _extract_window(*win, info.resolution, cfg), read)
    for (wr, wc, cr, cc), (m, g, u, wide, y) in zip(grid, found, strict=True):
        cols = slice(wc.start + cc.start, wc.start + cc.stop)
        for out, part in zip((mask, glare, unknown, unseen, yellow), (m, g, u, cv2.bitwise_or(u, wide), y), strict=True):
            core = part[cr, cc]
            rows = np.flatnonzero(core.any(axis=1))  # only rows that hold something: the others' pages stay unmapped
            if len(rows):
                out[wr.start + cr.start + rows, cols] = core[rows]
    pts = []
    for r in range(0, h, block):  # row-major, as np.nonzero of the whole mask
        rows, cols = np.nonzero(mask[r : r + block])
        pts.append(info.pixel_to_world(cols, rows + r))
    points = voxel_downsample(np.concatenate(pts), cfg.voxel)
    with_yellow = Colour.YELLOW.name.lower() in cfg.colours
    return AerialFeatures(mask, glare, points, UnknownRegions(unknown, info), unseen, yellow if with_yellow else None)


def _markings(
    bgr: np.ndarray, inside: np.ndarray, res: float, cfg: AerialSettings
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """(marking mask of the configured colours, its yellow part or None, local background)."""
    white, yellow, background = marking_masks(
        bgr, inside, res, cfg.segmentation, yellow=Colour.YELLOW.name.lower() in cfg.colours
    )
    mask = white if Colour.WHITE.name.lower() in cfg.colours else np.zeros_like(white)
    return (mask if yellow is None else cv2.bitwise_or(mask, yellow)), yellow, background


def estimate_marking_width(
    window: WindowReader, info: MapInfo, lane_width: float, cfg: AerialSettings, block: int = 2048, windows: int = 16
) -> float:
    """The map's widest marking (metres) before any width threshold is known: of the strokes up to half a lane wide,
    the area-weighted median width of the elongated blobs, per colour, the widest colour's (LaneMap measures the
    widths again on the final mask). A map of more than `windows` blocks is measured on that many blocks spread
    over it (more only while they show no marking): a median needs a sample, not the whole of a large map."""
    res = info.resolution
    loose = replace(cfg, segmentation=replace(cfg.segmentation, max_line_width=lane_width / 2))
    max_width_px = loose.segmentation.max_line_width / res
    with_white, with_yellow = (c.name.lower() in cfg.colours for c in (Colour.WHITE, Colour.YELLOW))
    grid = list(blocks((info.height, info.width), block, _reach(loose, res)))
    spread = np.unique(np.linspace(0, len(grid) - 1, min(windows, len(grid))).round().astype(int))
    order = [grid[i] for i in spread] + [grid[i] for i in np.setdiff1d(np.arange(len(grid)), spread)]
    blobs: list[list[tuple[np.ndarray, np.ndarray]]] = [[], []]  # per colour: (area, perimeter) of each block's blobs

    def widths() -> list[float]:
        out = []
        for found in blobs:
            if found:
                area, perimeter = (np.concatenate(a) for a in zip(*found, strict=True))
                width = typical_width_px(area, perimeter, area * res**2 >= cfg.segmentation.min_cluster_area)
                out += [] if width is None else [width * res]
        return out

    def shapes(item: tuple[tuple[np.ndarray, np.ndarray | None], slice, slice]) -> list[tuple[np.ndarray, np.ndarray] | None]:
        """Per colour, (area, perimeter) of one block's blobs (None: none, or the colour not asked for)."""
        (bgr, valid), cr, cc = item
        inside = np.ones(bgr.shape[:2], bool) if valid is None else valid
        white, yellow, _ = marking_masks(bgr, inside, res, loose.segmentation, yellow=with_yellow)
        out: list[tuple[np.ndarray, np.ndarray] | None] = []
        for mask in (white if with_white else None, yellow):
            area = perimeter = np.zeros(0)
            if mask is not None:
                _, area, perimeter = component_shapes(np.ascontiguousarray(remove_wide_strokes(mask, max_width_px)[cr, cc]))
            out.append((area[1:], perimeter[1:]) if len(area) > 1 else None)
        return out

    read = ((window(wr.start, wr.stop, wc.start, wc.stop), cr, cc) for wr, wc, cr, cc in order)
    for k, per_colour in enumerate(in_order(shapes, read)):
        if k >= len(spread) and widths():
            break
        for found, shape in zip(blobs, per_colour, strict=True):
            if shape is not None:
                found.append(shape)
    found = widths()
    require(bool(found), "extractor.marking_width", f"no line-shaped marking in {info.image}; give the marking width")
    return max(found)
