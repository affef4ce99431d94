"""Marking segmentation shared by the onboard and aerial extractors: white and yellow strokes.

Markings are thin and bright; white ones are unsaturated, yellow ones saturated and of yellow hue.
The local background of every pixel is the
morphological opening of the brightness with a disc wider than any marking (thin bright
strokes vanish from it; floor gradients, glare and wide white objects stay). A marking pixel
is brighter than (1 + contrast_threshold) times its local background: a ratio, so the test
follows exposure changes and still finds tape inside unsaturated reflections. The opening's erosion
takes the darkest pixel within the disc, which in raw image noise lies some 3 sigma below the floor's
level; `floor_smoothing_px` box-averages the brightness first (k x k pixels divide that bias by k), so a
dark, noisy floor (Duckietown's foam tiles) does not pass its own noise as paint.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from lanebench.errors import require


@dataclass(frozen=True)
class WhiteSegmentation:
    """Thresholds of the white top-hat segmentation (widths in metres, converted per raster)."""

    max_line_width: float = 0.06  # strokes wider than this are not markings
    contrast_threshold: float = 0.25  # a marking is this much brighter than its local background
    max_saturation: float = 0.35  # HSV saturation 0..1; white is unsaturated
    min_cluster_area: float = 0.0005  # m²; smaller connected blobs are noise
    yellow_hue_deg: tuple[float, float] = (35.0, 70.0)  # HSV hue range of yellow paint and tape (degrees)
    min_yellow_saturation: float = 0.35  # HSV saturation 0..1 a yellow marking has at least
    floor_smoothing_px: int = 1  # box average (k x k px) of the brightness the floor level is opened from (1: raw)

    def validate(self, prefix: str) -> None:
        require(self.max_line_width > 0, f"{prefix}.max_line_width", "must be > 0")
        lo, hi = self.yellow_hue_deg
        require(0 <= lo < hi <= 360, f"{prefix}.yellow_hue_deg", f"needs 0 <= low < high <= 360, got {[lo, hi]}")
        require(0 < self.min_yellow_saturation <= 1, f"{prefix}.min_yellow_saturation", "must be in (0, 1]")
        require(self.contrast_threshold > 0, f"{prefix}.contrast_threshold", "must be > 0")
        require(0 < self.max_saturation <= 1, f"{prefix}.max_saturation", "must be in (0, 1]")
        require(self.min_cluster_area >= 0, f"{prefix}.min_cluster_area", "must be >= 0")
        require(self.floor_smoothing_px >= 1, f"{prefix}.floor_smoothing_px", "must be >= 1 (1: the raw brightness)")


def brightness_and_saturation(bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(value = max channel, min channel) of a BGR uint8 image, both uint8 (HSV's V and, with
    them, S = (max - min) / max); OpenCV's per-channel max/min are much faster than numpy's."""
    b, g, r = cv2.split(bgr)
    return cv2.max(cv2.max(b, g), r), cv2.min(cv2.min(b, g), r)


@lru_cache(maxsize=8)
def disc_rectangles(k: int) -> tuple[np.ndarray, ...]:
    """Rectangular kernels whose union is OpenCV's k x k elliptic disc, one per distinct row width (the rows at
    least that wide are contiguous): an erosion or dilation by the disc is the min or max of those by the
    rectangles, exactly, and OpenCV's separable rectangle filters make the eight of a 25 px disc cheaper than
    its 490-point kernel."""
    widths = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)).sum(axis=1)
    rects = []
    for w in np.unique(widths):
        rows = np.flatnonzero(widths >= w)
        rects.append(cv2.getStructuringElement(cv2.MORPH_RECT, (int(w), int(rows[-1] - rows[0] + 1))))
    return tuple(rects)


def disc_filter(image: np.ndarray, k: int, dilate: bool) -> np.ndarray:
    """Erosion (dilate False) or dilation of `image` by the k x k elliptic disc (k odd: centred), OpenCV's borders
    (ignored)."""
    op, pick = (cv2.dilate, cv2.max) if dilate else (cv2.erode, cv2.min)
    rects = disc_rectangles(k)
    out = op(image, rects[0])
    for r in rects[1:]:
        pick(out, op(image, r), dst=out)
    return out


def local_background(value: np.ndarray, resolution: float, max_line_width: float, valid: np.ndarray | None = None) -> np.ndarray:
    """Brightness with every stroke thinner than 2 x max_line_width opened away, measured on `valid` pixels only
    (None: all): outside them (a BEV's unseen ground, black) the opening would take the dark fill for the floor
    where no disc fits inside the view (the apex of a BEV's view), and call the whole floor there bright."""
    k = max(3, round(2 * max_line_width / resolution) | 1)
    if valid is None or valid.all():
        return disc_filter(disc_filter(value, k, dilate=False), k, dilate=True)
    eroded = disc_filter(np.where(valid, value, 255).astype(np.uint8), k, dilate=False)  # the darkest valid pixel within the disc
    eroded[~valid] = 0  # only discs centred in the view count: one mostly outside it could sit on a line's end alone
    return disc_filter(eroded, k, dilate=True)


def white_marking_mask(
    bgr: np.ndarray, valid: np.ndarray, resolution: float, cfg: WhiteSegmentation
) -> tuple[np.ndarray, np.ndarray]:
    """(mask uint8 0/255 of thin white strokes inside `valid`, local background brightness)."""
    white, _, background = marking_masks(bgr, valid, resolution, cfg, yellow=False)
    return white, background


@lru_cache(maxsize=8)
def _thresholds(cfg: WhiteSegmentation) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """256-entry uint8 tables of the colour tests on 8-bit brightness v, channel minimum m and background b,
    each the float32 test's exact integer form: v > (1 + contrast) max(b, 8) is v > BRIGHT[b]; the HSV saturation
    (v - m) / max(v, 1) under max_saturation is m >= GREY[v], at least min_yellow_saturation is m < SATURATED[v];
    OpenCV's hue h (degrees / 2) in yellow_hue_deg is YELLOW[h] = 255."""
    levels = np.arange(256, dtype=np.float32)
    bright = np.floor(np.float32(1.0 + cfg.contrast_threshold) * np.maximum(levels, 8))  # v > t <=> v > floor(t)
    grey = levels - np.ceil(np.float32(cfg.max_saturation) * np.maximum(levels, 1.0)) + 1  # v - m < t <=> m > v - ceil(t)
    saturated = levels - np.ceil(np.float32(cfg.min_yellow_saturation) * np.maximum(levels, 1.0)) + 1
    lo, hi = cfg.yellow_hue_deg
    hue = levels * 2.0
    yellow = ((hue >= lo) & (hue <= hi)) * 255
    return tuple(np.clip(t, 0, 255).astype(np.uint8) for t in (bright, grey, saturated, yellow))  # type: ignore[return-value]


def marking_masks(
    bgr: np.ndarray, valid: np.ndarray, resolution: float, cfg: WhiteSegmentation, *, yellow: bool
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """(white mask, yellow mask or None when not asked for, local background brightness): both colours pass the
    same contrast test against the local background; white is unsaturated, yellow saturated and of yellow hue.
    The tests are table look-ups on the 8-bit channels (`_thresholds`), a few byte passes over a large map."""
    value, vmin = brightness_and_saturation(bgr)
    k = cfg.floor_smoothing_px
    floor = cv2.blur(value, (k, k)) if k > 1 else value
    background = local_background(floor, resolution, cfg.max_line_width, valid)
    bright_t, grey_t, saturated_t, yellow_t = _thresholds(cfg)
    bright = cv2.bitwise_and(cv2.compare(value, cv2.LUT(background, bright_t), cv2.CMP_GT), valid.astype(np.uint8) * 255)
    white = cv2.bitwise_and(bright, cv2.compare(vmin, cv2.LUT(value, grey_t), cv2.CMP_GE))
    if not yellow:
        return white, None, background
    hue = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)[..., 0]  # OpenCV's 8-bit hue is degrees / 2
    saturated = cv2.compare(vmin, cv2.LUT(value, saturated_t), cv2.CMP_LT)
    return white, cv2.bitwise_and(cv2.bitwise_and(bright, saturated), cv2.LUT(hue, yellow_t)), background


@dataclass(frozen=True)
class Blobs:
    """The 8-connected blobs of a 0/255 mask: a label per pixel (0 = background) and the pixel area per label."""

    labels: np.ndarray
    area: np.ndarray

    @classmethod
    def of(cls, mask: np.ndarray) -> Blobs:
        _, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        return cls(labels, stats[:, cv2.CC_STAT_AREA].astype(np.float64))


def remove_small_clusters(mask: np.ndarray, min_area_px: int) -> np.ndarray:
    """Drop 8-connected blobs smaller than min_area_px pixels."""
    if min_area_px <= 1:
        return mask
    return without_small_blobs(mask, min_area_px)[0]


def without_small_blobs(mask: np.ndarray, min_area_px: int) -> tuple[np.ndarray, Blobs]:
    """(mask without the blobs smaller than min_area_px pixels, the blobs of that mask): the one labelling serves
    the solid / dashed classes later (a dropped blob becomes background, the others keep their labels)."""
    found = Blobs.of(mask)
    keep = found.area >= min_area_px
    keep[0] = False
    labels = np.where(keep, np.arange(len(keep)), 0).astype(np.int32)[found.labels]  # one gather per pixel
    return cv2.compare(labels, 0, cv2.CMP_GT), Blobs(labels, np.where(keep, found.area, 0.0))


def wide_strokes(mask: np.ndarray, max_width_px: float) -> np.ndarray:
    """Where the mask is thicker than max_width_px (white objects, glare rims, light streaks), grown by one
    max width (bool): a marking there merges with the wide structure and cannot be told apart."""
    dist = cv2.distanceTransform(mask, cv2.DIST_L2, 3)
    wide = (dist > max_width_px / 2).astype(np.uint8)
    if not wide.any():
        return np.zeros(mask.shape, bool)
    r = max(1, int(np.ceil(max_width_px)))
    return disc_filter(wide, 2 * r + 1, dilate=True) > 0


def remove_wide_strokes(mask: np.ndarray, max_width_px: float) -> np.ndarray:
    """Drop the parts of the mask thicker than max_width_px and their surroundings within one max width,
    while keeping thin tape that merely touches them."""
    return np.where(wide_strokes(mask, max_width_px), 0, mask).astype(np.uint8)


def voxel_downsample(pts: np.ndarray, voxel: float) -> np.ndarray:
    """One point (the mean) per voxel of size `voxel` metres; voxel <= 0 keeps all."""
    return grid_downsample(pts, np.zeros(len(pts)), voxel)[0]


def component_shapes(mask: np.ndarray, blobs: Blobs | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(labels, area px, perimeter px: outer and hole boundaries) of the 8-connected blobs of a 0/255 mask (index 0 =
    background); `blobs`: the mask's blobs when already labelled (without_small_blobs).

    A thin strip of length L and width W has area L W and perimeter about 2 L: width 2 area / perimeter
    and length perimeter / 2 hold for curved strips too, where bounding boxes and moments do not.
    """
    found = Blobs.of(mask) if blobs is None else blobs
    perimeter = np.zeros(len(found.area))
    contours, _ = cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)  # holes too: a closed ring has two sides
    for c in contours:
        x, y = c[0, 0]
        perimeter[found.labels[y, x]] += cv2.arcLength(c, True)
    return found.labels, found.area, np.maximum(perimeter, 1.0)


def typical_width_px(area: np.ndarray, perimeter: np.ndarray, sel: np.ndarray) -> float | None:
    """Area-weighted median width (px) of the elongated blobs among `sel` (component_shapes' area and perimeter):
    the paint dominates by area, speckle and fragments do not move it. None when no blob is elongated."""
    width = 2.0 * area / perimeter
    cand = sel & (perimeter / 2.0 > 3 * width)
    if not cand.any():
        return None
    order = np.argsort(width[cand])
    cum = np.cumsum(area[cand][order])
    return float(width[cand][order][np.searchsorted(cum, cum[-1] / 2)])


def grid_downsample(pts: np.ndarray, labels: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """(mean point, label of its first point) per `cell`-sized square: an even spread without the bias of
    keeping one corner point per cell, and the labels survive (a square rarely straddles two markings)."""
    if cell <= 0 or len(pts) == 0:
        return pts, labels
    key = np.floor(pts / cell).astype(np.int64)
    key -= key.min(axis=0)
    _, first, inverse, counts = np.unique(
        key[:, 0] * (int(key[:, 1].max()) + 1) + key[:, 1], return_index=True, return_inverse=True, return_counts=True
    )
    means = np.column_stack([np.bincount(inverse, pts[:, k], len(counts)) for k in range(2)]) / counts[:, None]
    return means, labels[first]
