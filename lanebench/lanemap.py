"""The whole map's lane markings as one object, built once and shared by every localizer.

From the aerial marking mask it keeps only line-shaped components (width close to the marking
width, elongated), labels them solid or dashed by their length, measures the marking width,
dash length and dash period from the map itself, and precomputes, for each class and for all
markings together, a nearest-marking table over the whole raster (OpenCV's labelled distance
transform) and the local line normal of every marking pixel. A query is then one table read per
point: this is the likelihood field the robust tracker and the particle filter score against.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import cv2
import numpy as np

from lanebench.features.segment import component_shapes
from lanebench.recording import MapInfo


class LineClass(IntEnum):
    """Marking classes; UNKNOWN onboard points are matched against every marking."""

    SOLID = 0
    DASHED = 1
    UNKNOWN = 2


@dataclass(frozen=True)
class MapStats:
    """What the map says about its own paint, in metres (estimated, never assumed)."""

    marking_width: float
    dash_length: float | None  # None: the map has no dashed lines
    dash_period: float | None  # dash + gap
    n_components: int
    n_kept: int
    n_dropped: int
    pixels_kept: int
    pixels_dropped: int


@dataclass
class NearestTable:
    """Nearest marking pixel of every map cell for one class (labels into the class's pixel list)."""

    labels: np.ndarray  # (H, W) int32, 0 = no marking of this class at all
    world: np.ndarray  # (M + 1, 2) float64 world position of each label (row 0 unused)
    normal: np.ndarray  # (M + 1, 2) float64 unit line normal at each label


def _split_short_long(lengths: np.ndarray) -> float | None:
    """Length that separates dashes from solid lines: the widest ratio gap (> 2x) in the sorted lengths."""
    if len(lengths) < 2:
        return None
    s = np.sort(lengths)
    ratios = s[1:] / np.maximum(s[:-1], 1e-12)
    i = int(np.argmax(ratios))
    return float(np.sqrt(s[i] * s[i + 1])) if ratios[i] > 2.0 else None


def _normals(mask: np.ndarray, sigma_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel unit normal (image u, v) of the lines in a mask, from its smoothed structure tensor."""
    m = cv2.GaussianBlur(mask.astype(np.float32) / 255.0, (0, 0), sigma_px)
    gu = cv2.Sobel(m, cv2.CV_32F, 1, 0, ksize=3)
    gv = cv2.Sobel(m, cv2.CV_32F, 0, 1, ksize=3)
    juu = cv2.GaussianBlur(gu * gu, (0, 0), sigma_px)
    jvv = cv2.GaussianBlur(gv * gv, (0, 0), sigma_px)
    juv = cv2.GaussianBlur(gu * gv, (0, 0), sigma_px)
    angle = 0.5 * np.arctan2(2.0 * juv, juu - jvv)  # direction of strongest change = across the line
    return np.cos(angle), np.sin(angle)


def centre_ridge(sel: np.ndarray) -> np.ndarray:
    """The middle of every stroke of a boolean mask: pixels at least as deep inside as their 8 neighbours."""
    dist = cv2.distanceTransform(sel.astype(np.uint8), cv2.DIST_L2, 5)
    return sel & (dist >= cv2.dilate(dist, np.ones((3, 3), np.uint8)) - 1e-3)


@dataclass
class LaneMap:
    """Classified, cleaned marking raster of the whole map with per-class nearest tables."""

    info: MapInfo
    mask: np.ndarray  # (H, W) uint8 0/255 kept markings
    classes: np.ndarray  # (H, W) int8: -1 no marking, else LineClass
    stats: MapStats
    tables: dict[LineClass, NearestTable] = field(repr=False)
    derived: dict[Any, Any] = field(default_factory=dict, repr=False, compare=False)  # built from this map once, by key

    @classmethod
    def build(
        cls,
        marking_mask: np.ndarray,
        info: MapInfo,
        glare: np.ndarray | None = None,
        line_width_hint: float | None = None,
        clean: bool = True,
    ) -> LaneMap:
        """Clean and classify a 0/255 marking mask (the aerial extractor's) and build the tables.

        A fragment that touches suppressed glare may be a marking cut short by it: it is kept if its
        width is a marking's, whatever its length. `clean=False` keeps every blob (the ablation)."""
        res = info.resolution
        labels, area, perim = component_shapes(marking_mask)
        width_px = 2.0 * area / perim  # a thin strip of length L, width W: area L W, perimeter ~ 2 L
        length_px = perim / 2.0
        real = np.arange(len(area)) > 0
        if line_width_hint is not None:
            w_mark = line_width_hint / res
        else:  # area-weighted median width of the elongated blobs: the paint dominates by area
            cand = real & (length_px > 3 * width_px)
            order = np.argsort(width_px[cand])
            cum = np.cumsum(area[cand][order])
            w_mark = float(width_px[cand][order][np.searchsorted(cum, cum[-1] / 2)]) if cand.any() else 1.0
        cut = np.zeros(len(area), bool)
        if glare is not None and glare.any():
            near_glare = cv2.dilate(glare, np.ones((5, 5), np.uint8)) > 0
            cut[np.unique(labels[near_glare & (marking_mask > 0)])] = True
        line_like = real & (width_px >= 0.5 * w_mark) & (width_px <= 2.0 * w_mark) & ((length_px >= 3.0 * w_mark) | cut)
        if not clean:
            line_like = real.copy()
        split = _split_short_long(length_px[line_like & ~cut])
        dashed = line_like & (length_px < split) if split is not None else np.zeros_like(line_like)
        comp_class = np.full(len(area), -1, np.int8)
        comp_class[line_like] = LineClass.SOLID
        comp_class[dashed] = LineClass.DASHED
        classes = comp_class[labels]
        kept = (classes >= 0).astype(np.uint8) * 255
        dash_len = period = None
        if dashed.any():
            whole = dashed & ~cut
            dash_len = float(np.median(length_px[whole] - width_px[whole])) * res if whole.any() else None
            ids = np.flatnonzero(dashed)
            if len(ids) > 1:
                rr, cc = np.nonzero(np.isin(labels, ids))
                lab = labels[rr, cc]
                count = np.bincount(lab, minlength=len(area))[ids]
                c = np.column_stack([np.bincount(lab, cc, len(area))[ids], np.bincount(lab, rr, len(area))[ids]]) / count[:, None]
                d = np.sqrt(((c[:, None, :] - c[None, :, :]) ** 2).sum(-1))
                np.fill_diagonal(d, np.inf)
                period = float(np.median(d.min(axis=1))) * res
        stats = MapStats(
            marking_width=float(w_mark * res),
            dash_length=dash_len,
            dash_period=period,
            n_components=int(real.sum()),
            n_kept=int(line_like.sum()),
            n_dropped=int(real.sum() - line_like.sum()),
            pixels_kept=int((kept > 0).sum()),
            pixels_dropped=int((marking_mask > 0).sum() - (kept > 0).sum()),
        )
        nu, nv = _normals(kept, max(1.0, w_mark))
        tables = {c: cls._table(classes == c if c != LineClass.UNKNOWN else classes >= 0, info, nu, nv) for c in LineClass}
        return cls(info, kept, classes, stats, tables)

    @staticmethod
    def _table(sel: np.ndarray, info: MapInfo, nu: np.ndarray, nv: np.ndarray) -> NearestTable:
        """Nearest-centreline table of one class: distances are measured to the paint's centre ridge, so a
        point anywhere on a marking has its offset from the marking's middle as residual (not 0)."""
        rows, cols = np.nonzero(centre_ridge(sel))  # row-major: OpenCV's label order for DIST_LABEL_PIXEL
        world = np.vstack([np.zeros((1, 2)), info.pixel_to_world(cols, rows)])
        normal = np.vstack([[1.0, 0.0], np.column_stack([nu[rows, cols], -nv[rows, cols]])])  # image v points down
        if len(rows) == 0:
            return NearestTable(np.zeros(sel.shape, np.int32), world, normal)
        src = np.full(sel.shape, 255, np.uint8)
        src[rows, cols] = 0
        _, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, cv2.DIST_MASK_5, labelType=cv2.DIST_LABEL_PIXEL)
        return NearestTable(labels.astype(np.int32), world, normal)

    def nearest(self, pts: np.ndarray, cls: np.ndarray | LineClass) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(nearest marking world point Nx2, its line normal Nx2, inside-map mask) of Nx2 world points,
        each matched only within its class (UNKNOWN: against every marking)."""
        info = self.info
        u = np.floor((pts[:, 0] - info.origin[0]) / info.resolution).astype(np.int64)
        v = np.floor(info.height - (pts[:, 1] - info.origin[1]) / info.resolution).astype(np.int64)
        inside = (u >= 0) & (u < info.width) & (v >= 0) & (v < info.height)
        flat = np.where(inside, v * info.width + np.clip(u, 0, info.width - 1), 0)
        flat = np.clip(flat, 0, info.width * info.height - 1)
        q = np.zeros((len(pts), 2))
        n = np.zeros((len(pts), 2))
        cls_arr = np.broadcast_to(np.asarray(cls, dtype=np.int8), (len(pts),))
        for c in np.unique(cls_arr):
            sel = cls_arr == c
            t = self.tables[LineClass(int(c))]
            lab = t.labels.reshape(-1).take(flat[sel])
            inside[sel] &= lab > 0
            q[sel] = t.world[lab]
            n[sel] = t.normal[lab]
        return q, n, inside

    def summary(self) -> dict[str, float | int | None]:
        """The map's measured paint and what cleaning kept, for the run summary."""
        s = self.stats
        return {
            "map_marking_width_m": s.marking_width,
            "map_dash_length_m": s.dash_length,
            "map_dash_period_m": s.dash_period,
            "map_components_kept": s.n_kept,
            "map_components_dropped": s.n_dropped,
            "map_points_kept": s.pixels_kept,
            "map_points_dropped": s.pixels_dropped,
        }
