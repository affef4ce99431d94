"""Onboard lane features, as in the paper: BEV, ground ROI, white (and, when asked, yellow) segmentation, small-cluster
removal, second-order polynomial fits with pixels outside the fitted bands removed, and the
surviving pixels as a 2-D point cloud in vehicle metres.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from lanebench.camera import BirdsEyeView
from lanebench.errors import require
from lanebench.features.segment import (
    Blobs,
    WhiteSegmentation,
    grid_downsample,
    marking_masks,
    remove_wide_strokes,
    without_small_blobs,
)
from lanebench.lanemap import Colour, check_colours


@dataclass(frozen=True)
class PolyFitSettings:
    """Sliding-window search for lane lines and the band kept around each quadratic y(x)."""

    enabled: bool = True
    n_windows: int = 8
    window_half_width: float = 0.06  # metres
    min_separation: float = 0.12  # metres between line starts
    min_pixels: int = 40  # pixels a line needs to be fitted
    band: float = 0.04  # metres kept either side of a fitted line
    max_lines: int = 4


@dataclass(frozen=True)
class OnboardSettings:
    """Everything the onboard extractor needs besides the camera and BEV."""

    segmentation: WhiteSegmentation = field(default_factory=WhiteSegmentation)
    polyfit: PolyFitSettings = field(default_factory=PolyFitSettings)
    roi_erode_px: int = 3  # shrink the valid ground area to drop warp borders
    voxel: float = 0.0  # metres; 0 keeps every pixel
    scale: float = 1.0  # multiplies vehicle-frame coordinates (lane-width consistency)
    colours: tuple[str, ...] = ("white",)  # marking colours extracted (extractor.classes)

    def validate(self) -> None:
        self.segmentation.validate("extractor.onboard")
        check_colours(self.colours, "extractor.classes")
        require(self.voxel >= 0, "extractor.onboard.voxel", "must be >= 0")
        require(self.scale > 0, "extractor.onboard.scale", f"must be > 0, got {self.scale}")
        require(self.polyfit.n_windows >= 1, "extractor.onboard.polyfit.n_windows", "must be >= 1")
        require(self.polyfit.band > 0, "extractor.onboard.polyfit.band", "must be > 0")


@dataclass
class LaneFit:
    """A fitted lane line y = a x² + b x + c in vehicle metres, with the x range it covers."""

    coeffs: np.ndarray
    x_min: float
    x_max: float
    n_pixels: int


@dataclass
class OnboardFeatures:
    """One frame's features: the BEV, the final mask, the lane fits and the vehicle-frame cloud."""

    bev: np.ndarray
    mask: np.ndarray
    fits: list[LaneFit]
    points: np.ndarray
    time_bev_s: float
    time_extract_s: float
    colours: np.ndarray | None = None  # per point Colour (int8); None: white markings only were extracted
    blobs: Blobs | None = None  # the final mask's blobs (None: not labelled, the lane fits cut some)


def _peaks(hist: np.ndarray, min_sep: int, min_count: float, max_n: int) -> list[int]:
    order = np.argsort(hist)[::-1]
    chosen: list[int] = []
    for i in order:
        if hist[i] < min_count or len(chosen) >= max_n:
            break
        if all(abs(int(i) - c) >= min_sep for c in chosen):
            chosen.append(int(i))
    return sorted(chosen)


def fit_lane_lines(x: np.ndarray, y: np.ndarray, x_range: tuple[float, float], cfg: PolyFitSettings, res: float) -> list[LaneFit]:
    """Find up to max_lines lines by lateral histogram peaks and sliding windows; fit quadratics."""
    if len(x) < cfg.min_pixels:
        return []
    x0, x1 = x_range
    near = x < x0 + 0.5 * (x1 - x0)
    y_lo, y_hi = float(y.min()) - res, float(y.max()) + res
    bins = max(1, int(np.ceil((y_hi - y_lo) / res)))
    hist, edges = np.histogram(y[near] if near.sum() >= cfg.min_pixels else y, bins=bins, range=(y_lo, y_hi))
    hist = np.convolve(hist, np.ones(5) / 5, mode="same")
    starts = _peaks(hist, max(1, int(cfg.min_separation / res)), cfg.min_pixels / 20, cfg.max_lines)
    win_h = (x1 - x0) / cfg.n_windows
    rows = [np.flatnonzero((x >= x0 + w * win_h) & (x < x0 + (w + 1) * win_h)) for w in range(cfg.n_windows)]
    row_y = [y[r] for r in rows]  # each window row's points once, in their order, for every line
    fits: list[LaneFit] = []
    for p in starts:
        centre = 0.5 * (edges[p] + edges[p + 1])
        slope = 0.0  # lateral drift per window, extrapolated so that windows follow curves
        taken = np.zeros(len(x), bool)
        for w in range(cfg.n_windows):
            sel = np.abs(row_y[w] - centre) < cfg.window_half_width
            taken[rows[w][sel]] = True
            if sel.sum() >= 5:
                found = float(np.mean(row_y[w][sel]))
                slope = found - centre + slope if w > 0 else 0.0
                centre = found
            centre += slope
        if taken.sum() < cfg.min_pixels:
            continue
        xs, ys = x[taken], y[taken]
        deg = 2 if np.ptp(xs) > 0.2 else 1
        coeffs = np.polyfit(xs, ys, deg)
        if deg == 1:
            coeffs = np.concatenate([[0.0], coeffs])
        fits.append(LaneFit(coeffs, float(xs.min()), float(xs.max()), int(taken.sum())))
    return fits


def keep_near_fits(x: np.ndarray, y: np.ndarray, fits: list[LaneFit], band: float) -> np.ndarray:
    """Boolean mask of points within `band` (lateral) of at least one fitted line."""
    keep = np.zeros(len(x), bool)
    for f in fits:
        keep |= np.abs(np.polyval(f.coeffs, x) - y) <= band
    return keep


def keep_components(labels: np.ndarray, near: np.ndarray, min_fraction: float = 0.5) -> np.ndarray:
    """Extend `near` to whole blobs: a blob stays when most of its pixels lie near a fitted line,
    so a line that curves out of its quadratic's band near the horizon is kept in one piece."""
    n = int(labels.max()) + 1
    total = np.bincount(labels, minlength=n)
    inside = np.bincount(labels, weights=near.astype(np.float64), minlength=n)
    return (inside >= min_fraction * np.maximum(total, 1))[labels] | near


@dataclass
class OnboardExtractor:
    """Camera image -> BEV -> lane mask -> vehicle-frame point cloud."""

    bev: BirdsEyeView
    settings: OnboardSettings = field(default_factory=OnboardSettings)

    def __post_init__(self) -> None:
        self.settings.validate()
        r = self.settings.roi_erode_px
        valid = self.bev.valid.astype(np.uint8)
        self._roi = cv2.erode(valid, np.ones((2 * r + 1, 2 * r + 1), np.uint8)).astype(bool) if r > 0 else valid.astype(bool)
        rows, cols = self.bev.spec.shape
        cc, rr = np.meshgrid(np.arange(cols), np.arange(rows))
        self._xy = self.bev.spec.pixel_to_vehicle(cc.ravel(), rr.ravel()).reshape(rows, cols, 2)

    @property
    def roi(self) -> np.ndarray:
        """Boolean BEV mask of the ground the extractor looks at (the valid view, eroded)."""
        return self._roi

    def extract(self, image_bgr: np.ndarray) -> OnboardFeatures:
        """Features of one camera image (BGR uint8)."""
        s = self.settings
        t0 = time.perf_counter()
        bev = self.bev.warp(image_bgr)
        t1 = time.perf_counter()
        res = self.bev.spec.resolution
        white, yellow, _ = marking_masks(bev, self._roi, res, s.segmentation, yellow=Colour.YELLOW.name.lower() in s.colours)
        mask = white if Colour.WHITE.name.lower() in s.colours else np.zeros_like(white)
        if yellow is not None:
            mask = cv2.bitwise_or(mask, yellow)
        mask = remove_wide_strokes(mask, s.segmentation.max_line_width / res)
        mask, blobs = without_small_blobs(mask, int(s.segmentation.min_cluster_area / res**2))
        rr, cc = np.nonzero(mask)
        xy = self._xy[rr, cc]
        colours = None if yellow is None else np.where(yellow[rr, cc] > 0, Colour.YELLOW, Colour.WHITE).astype(np.int8)
        fits: list[LaneFit] = []
        if s.polyfit.enabled and len(xy):
            spec = self.bev.spec
            fits = fit_lane_lines(xy[:, 0], xy[:, 1], (spec.x_min, spec.x_max), s.polyfit, res)
            if fits:
                keep = keep_components(blobs.labels[rr, cc], keep_near_fits(xy[:, 0], xy[:, 1], fits, s.polyfit.band))
                mask[rr[~keep], cc[~keep]] = 0
                blobs = blobs if keep.all() else None
                xy = xy[keep]
                colours = None if colours is None else colours[keep]
        pts, labels = grid_downsample(xy, np.zeros(len(xy), np.int8) if colours is None else colours, s.voxel)
        t2 = time.perf_counter()
        return OnboardFeatures(bev, mask, fits, pts * s.scale, t1 - t0, t2 - t1, None if colours is None else labels, blobs)


def lane_spacing(fits: list[LaneFit], x: float) -> float | None:
    """Median lateral spacing of adjacent fitted lines at distance x ahead (None if < 2 lines)."""
    if len(fits) < 2:
        return None
    ys = np.sort([np.polyval(f.coeffs, x) for f in fits])
    return float(np.median(np.diff(ys)))
