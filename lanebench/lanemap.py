"""The whole map's lane markings as one object, built once and shared by every localizer.

From the aerial marking mask it keeps only line-shaped components (width close to the marking
width, elongated), labels them solid or dashed by their length, measures the marking width,
dash length and dash period from the map itself, and precomputes, for each class and for all
markings together, a nearest-marking table (OpenCV's labelled distance transform) and the local
line normal of every marking pixel. A query is then a few table reads per point: this is the
likelihood field the robust tracker and the particle filter score against.

Large maps: components are labelled in row strips cut on empty rows, ridges, normals and tables are
computed in blocks grown by their reach, and a table may be limited to a band around the paint and
is stored in small tiles that exist only where the band is, so memory and set-up grow with the map's
paint, and the answers are those of the whole-raster computation.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from enum import IntEnum
from typing import TYPE_CHECKING, Any, TypeVar

import cv2
import numpy as np
from scipy.spatial import cKDTree

from lanebench.errors import require
from lanebench.features.segment import component_shapes, disc_filter, typical_width_px
from lanebench.recording import MapInfo

if TYPE_CHECKING:  # features.aerial imports this module's colours
    from lanebench.features.aerial import UnknownRegions

TILE_BITS = 4
TILE = 1 << TILE_BITS  # side of a stored nearest-table tile (pixels)
BLOCK = 32 * TILE  # side of the blocks the ridge, normals and tables are computed in
STRIP_ROWS = 2048  # rows per strip when labelling components (cut only on empty rows)


class LineClass(IntEnum):
    """Marking classes; UNKNOWN onboard points are matched against every marking, and UNKNOWN map paint (a dash
    and a solid line in line: one is the other's mislabelled piece) by points of either class."""

    SOLID = 0
    DASHED = 1
    UNKNOWN = 2


class Colour(IntEnum):
    """Paint colour, a second attribute of a marking beside its LineClass."""

    WHITE = 0
    YELLOW = 1


N_LINE = len(LineClass)
COLOUR_NAMES = tuple(c.name.lower() for c in Colour)  # extractor.classes and the world's paint use these names


def check_colours(colours: tuple[str, ...], key: str) -> None:
    """One-line error unless `colours` is a non-empty list of distinct COLOUR_NAMES."""
    ok = len(colours) > 0 and len(set(colours)) == len(colours) and set(colours) <= set(COLOUR_NAMES)
    require(ok, key, f"must be a non-empty list of {', '.join(COLOUR_NAMES)}, got {list(colours)}")


def with_colour(line: np.ndarray, colour: np.ndarray | None) -> np.ndarray:
    """Class codes matched within their colour too: LineClass + N_LINE x (1 + Colour) per point (colour None:
    the plain LineClass codes, which match markings of either colour)."""
    if colour is None:
        return line
    return (np.asarray(line, np.int8) + N_LINE * (1 + np.asarray(colour, np.int8))).astype(np.int8)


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
    yellow_width: float | None = None  # the yellow markings' width (None: the map has none)


@dataclass
class NearestTable:
    """Nearest centre-ridge pixel of one class for every map cell within `band` of one, stored in square
    tiles that exist only where such cells are (memory follows the paint, not the map's area). A cell holds
    the rank of its label among the labels its block uses (few: a block sees only nearby paint)."""

    world: np.ndarray  # (M + 1, 2) float64 world position of each label (row 0: no marking)
    normal: np.ndarray  # (M + 1, 2) float64 unit line normal at each label
    directory: np.ndarray  # (ceil(H / TILE), ceil(W / TILE)) int32 tile slot, 0 = the empty tile (no cell in the band)
    cells: np.ndarray  # (S * TILE * TILE,) rank of each cell's label among its block's candidates (uint16 unless more)
    first: np.ndarray  # (S,) int64 where each tile's candidates (those of its block) start in `candidates`
    candidates: np.ndarray  # int32 labels (0 = none within the band) per block, block after block
    open_end: np.ndarray  # (M + 1,) bool: the marking may go on unseen here (it runs into an unknown region)

    def labels(self, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Label (0 = no marking within the band) of the map cells at integer rows v, columns u."""
        slot = self.directory.take((v >> TILE_BITS) * self.directory.shape[1] + (u >> TILE_BITS)).astype(np.int64)
        rank = self.cells.take((slot << (2 * TILE_BITS)) + ((v & (TILE - 1)) << TILE_BITS) + (u & (TILE - 1)))
        return self.candidates.take(self.first.take(slot) + rank)


ClassGroups = list[tuple[int, np.ndarray]]


def class_groups(cls: np.ndarray | LineClass, n: int) -> ClassGroups:
    """(class code, indices of the points of that code) of each code among `n` points' codes (one code: all)."""
    codes = np.broadcast_to(np.asarray(cls, dtype=np.int8), (n,))
    present = np.flatnonzero(np.bincount(codes.astype(np.intp))).tolist()  # small codes >= 0: counted, not sorted
    if len(present) == 1:
        return [(present[0], np.arange(n))]
    return [(c, np.flatnonzero(codes == c)) for c in present]


T = TypeVar("T")
R = TypeVar("R")
AMBIGUOUS_DASHES = 2000  # dashes whose neighbourhoods _ambiguous_ends gathers at once (a memory bound)
DASH_PATTERN = 4  # whole components of one length (within DASH_SPREAD of each other) that make a dash pattern
DASH_SPREAD = 1.25


def _split_short_long(whole: np.ndarray, shortened: np.ndarray | None = None) -> float | None:
    """Length that separates dashes from solid lines (None: no dashes), from the lengths of whole components
    and of `shortened` ones (cut by glare, a light streak or the map's edge: their markings are longer).

    Dashes repeat: the largest group of whole lengths within 25 % of each other (at least DASH_PATTERN) is the
    dash pattern, and the split is the first gap of more than 2x above it. The widest gap anywhere is not:
    solid lines come in any lengths, and the gap between a 2.5 m line and a 9 m one can be wider than the gap
    between a dash and the shortest solid line. Where every solid line is cut somewhere, the shortened pieces
    above the pattern show the gap."""
    if len(whole) < DASH_PATTERN:
        return None
    s = np.sort(whole)
    members = np.searchsorted(s, DASH_SPREAD * s, side="right") - np.arange(len(s))  # the group from each length up
    start = int(np.argmax(members))  # the largest group (the shortest of equals)
    if members[start] < DASH_PATTERN:
        return None
    top = s[start + int(members[start]) - 1]
    for longer in (s[s >= top], np.sort(np.r_[s[s >= top], [] if shortened is None else shortened[shortened > top]])):
        above = np.flatnonzero(longer[1:] > 2.0 * longer[:-1])
        if len(above):
            i = int(above[0])
            return float(np.sqrt(longer[i] * longer[i + 1]))
    return None


def _structure_tensor(mask: np.ndarray, sigma_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Juu, Jvv, Juv) float32: the smoothed structure tensor of a 0/255 mask's lines."""
    m = cv2.GaussianBlur(mask.astype(np.float32) / 255.0, (0, 0), sigma_px)
    gu = cv2.Sobel(m, cv2.CV_32F, 1, 0, ksize=3)
    gv = cv2.Sobel(m, cv2.CV_32F, 0, 1, ksize=3)
    return tuple(cv2.GaussianBlur(a * b, (0, 0), sigma_px) for a, b in ((gu, gu), (gv, gv), (gu, gv)))  # type: ignore[return-value]


def _normal(juu: np.ndarray, jvv: np.ndarray, juv: np.ndarray) -> np.ndarray:
    """Nx2 unit line normals (image u, -v: world axes) from structure tensor entries."""
    angle = 0.5 * np.arctan2(2.0 * juv, juu - jvv)  # direction of strongest change = across the line
    return np.column_stack([np.cos(angle), -np.sin(angle)])


def _ridge_normals(ridge_uv: np.ndarray, which: np.ndarray, radius_px: float) -> np.ndarray:
    """World-frame unit normals at ridge pixels `which`: across the principal direction of the ridge pixels
    within `radius_px` (image v points down, so the world normal flips its second component)."""
    tree = cKDTree(ridge_uv)
    out = np.empty((len(which), 2))
    for k, neighbours in enumerate(tree.query_ball_point(ridge_uv[which], radius_px)):
        d = ridge_uv[neighbours] - ridge_uv[neighbours].mean(axis=0)
        _, vecs = np.linalg.eigh(d.T @ d)
        out[k] = vecs[0, 0], -vecs[1, 0]  # eigenvector of the smallest spread = across the line
    return out


def centre_ridge(sel: np.ndarray) -> np.ndarray:
    """The middle of every stroke of a boolean mask: pixels at least as deep inside as their 8 neighbours."""
    dist = cv2.distanceTransform(sel.astype(np.uint8), cv2.DIST_L2, 5)
    return sel & (dist >= cv2.dilate(dist, np.ones((3, 3), np.uint8)) - 1e-3)


def _strips(mask: np.ndarray, rows: int) -> list[tuple[int, int]]:
    """Row ranges of at least `rows` rows that start and end on an empty row of the mask (neighbours share
    it): no 8-connected blob crosses or touches a cut, so each is labelled whole inside one range."""
    h = mask.shape[0]
    empty = np.concatenate([~mask[r : r + rows].any(axis=1) for r in range(0, h, rows)])
    out, start = [], 0
    while start + rows < h:
        later = np.flatnonzero(empty[start + rows :])
        if not len(later):
            break
        cut = start + rows + int(later[0])
        out.append((start, cut + 1))
        start = cut
    return [*out, (start, h)]


@dataclass
class _Components:
    """Shapes of the mask's 8-connected blobs (index 0 = background), labelled strip by strip."""

    area: np.ndarray
    perimeter: np.ndarray
    cut: np.ndarray  # touches suppressed glare: its length is not its marking's, which may go on under the glare
    edge: np.ndarray  # touches the map's edge: its length is not its marking's either
    hidden: np.ndarray  # touches a region the map cannot show a marking in (glare, a light streak): nor is this
    sum_col: np.ndarray  # pixel column and row sums (centroids)
    sum_row: np.ndarray
    strips: list[tuple[int, int, int, np.ndarray]]  # (first row, end row, label offset, labels of its marking pixels)

    @classmethod
    def of(cls, mask: np.ndarray, glare: np.ndarray | None, unknown: np.ndarray | None = None) -> _Components:
        h = mask.shape[0]
        background = ((0.0, float), (1.0, float), *((False, bool),) * 3, (0.0, float), (0.0, float))  # label 0
        parts: list[list[np.ndarray]] = [[np.array([v], t)] for v, t in background]
        strips, offset = [], 0
        for r0, r1 in _strips(mask, STRIP_ROWS):
            labels, area, perim = component_shapes(mask[r0:r1])
            n = len(area)
            rr, cc = np.nonzero(mask[r0:r1])
            lab = labels[rr, cc]
            rims = [labels[:, 0], labels[:, -1], *([labels[0]] if r0 == 0 else []), *([labels[-1]] if r1 == h else [])]
            edge = np.zeros(n, bool)
            edge[np.concatenate(rims)] = True
            cut, hidden = (_touching(region, labels, n, mask, r0, r1) for region in (glare, unknown))
            for acc, v in zip(
                parts, (area, perim, cut, edge, hidden | cut, np.bincount(lab, cc, n), np.bincount(lab, rr + r0, n)), strict=True
            ):
                acc.append(v[1:])
            strips.append((r0, r1, offset, lab))
            offset += n - 1
        area, perim, cut, edge, hidden, sc, sr = (np.concatenate(p) for p in parts)
        return cls(area, perim, cut, edge, hidden, sc, sr, strips)


def _touching(region: np.ndarray | None, labels: np.ndarray, n: int, mask: np.ndarray, r0: int, r1: int) -> np.ndarray:
    """Per label (n of them) of the strip mask[r0:r1]: does its blob come within 2 px of `region` (a 5x5
    dilation, which reaches 2 rows beyond the strip)?"""
    out = np.zeros(n, bool)
    if region is None or not region[max(r0 - 2, 0) : r1 + 2].any():
        return out
    g0, g1 = max(r0 - 2, 0), min(r1 + 2, mask.shape[0])
    win = region[g0:g1].astype(np.uint8)
    near = cv2.dilate(win, np.ones((5, 5), np.uint8))[r0 - g0 : r1 - g0] > 0
    out[np.unique(labels[near & (mask[r0:r1] > 0)])] = True
    return out


def _ambiguous_ends(
    mask: np.ndarray, comps: _Components, comp_class: np.ndarray, period_px: float, width_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the map pixels whose line class the map cannot tell: a dash in line with a solid
    line, within one dash period beyond the dash's end, and that line's paint within one period of where they
    meet (all of it where dashes meet it at both ends). Either is the other's mislabelled piece: dashes merged
    into one long blob by a light streak read as a solid line between the dashes of their run, a solid line
    cut short by glare reads as a dash beside the rest of it. Matched as either class, such paint fits a camera
    that reads it right; a solid line beside dashes (a lane width away) is not in line with them."""
    rows, cols, comp = [], [], []
    for r0, r1, offset, lab in comps.strips:  # the pixels of solid lines and dashes only, in int32: a large map's
        rr, cc = np.nonzero(mask[r0:r1])  # tens of millions of marking pixels
        kk = offset + lab
        judged = comp_class[kk] >= 0
        rows.append((rr[judged] + r0).astype(np.int32))
        cols.append(cc[judged].astype(np.int32))
        comp.append(kk[judged].astype(np.int32))
    r, c, k = (np.concatenate(a) if a else np.zeros(0, np.int32) for a in (rows, cols, comp))
    kind = comp_class[k]
    solid, dash = np.flatnonzero(kind == LineClass.SOLID), np.flatnonzero(kind == LineClass.DASHED)
    none = (np.zeros(0, np.int64), np.zeros(0, np.int64))
    if not len(solid) or not len(dash):
        return none
    # each dash's centroid, axis and extent along it (pixel second moments)
    n = len(comp_class)
    count = np.maximum(np.bincount(k[dash], minlength=n), 1)
    mc = np.bincount(k[dash], c[dash], n) / count
    mr = np.bincount(k[dash], r[dash], n) / count
    dc, dr = c[dash] - mc[k[dash]], r[dash] - mr[k[dash]]
    scc, srr, scr = (np.bincount(k[dash], w, n) / count for w in (dc * dc, dr * dr, dc * dr))
    angle = 0.5 * np.arctan2(2.0 * scr, scc - srr)  # the principal axis
    ac, ar = np.cos(angle), np.sin(angle)
    along = dc * ac[k[dash]] + dr * ar[k[dash]]
    hi, lo = np.full(n, -np.inf), np.full(n, np.inf)
    np.maximum.at(hi, k[dash], along)
    np.minimum.at(lo, k[dash], along)
    ids = np.unique(k[dash])
    spread = np.sqrt(np.maximum(scc + srr, 0.0) ** 2 - 4.0 * (scc * srr - scr**2)) / 2.0  # (l1 - l2) / 2
    l1, l2 = (scc + srr) / 2.0 + spread, (scc + srr) / 2.0 - spread
    ids = ids[l1[ids] >= 9.0 * np.maximum(l2[ids], 1e-9)]  # a dash is a bar, three times longer than wide at least
    if not len(ids):
        return none
    tree = cKDTree(np.column_stack([c[solid], r[solid]]))
    owners, contacts = [], []
    # a few thousand dashes at a time: each finds the solid paint within its reach, a thousand pixels or more, and
    # a large map's tens of thousands of dashes at once held gigabytes of those lists (5.3 GB at 20000 x 20000 px)
    for part in np.array_split(ids, -(-len(ids) // AMBIGUOUS_DASHES)):
        reach = np.maximum(hi[part], -lo[part]) + period_px
        near = tree.query_ball_point(np.column_stack([mc[part], mr[part]]), reach)
        owner = np.repeat(part, [len(x) for x in near])
        hits = solid[np.concatenate([np.asarray(x, np.int64) for x in near])] if len(owner) else np.zeros(0, np.int64)
        qc, qr = c[hits] - mc[owner], r[hits] - mr[owner]
        t = qc * ac[owner] + qr * ar[owner]
        across = np.abs(qr * ac[owner] - qc * ar[owner])
        beyond = ((t > hi[owner]) & (t <= hi[owner] + period_px)) | ((t < lo[owner]) & (t >= lo[owner] - period_px))
        touch = np.flatnonzero(beyond & (across <= 2.0 * width_px))  # meets the dash's end
        owners.append(owner[touch])
        contacts.append(hits[touch])
    contact, touch_owner = np.concatenate(contacts), np.concatenate(owners)
    if not len(contact):
        return none
    # the line's paint within one period of each meeting point, of the line that meets it
    grown = tree.query_ball_point(np.column_stack([c[contact], r[contact]]), period_px)
    which = np.repeat(np.arange(len(contact)), [len(x) for x in grown])
    got = solid[np.concatenate([np.asarray(x, np.int64) for x in grown])]
    same = k[got] == k[contact[which]]
    which, got = which[same], got[same]
    # in line: the line there runs along the dash (a bend turns a lane line by less than 45 degrees over one
    # dash period; a line the dash's axis merely points at, across it, is another marking), and the dash lies
    # on the line's continuation
    m = len(contact)
    cnt = np.maximum(np.bincount(which, minlength=m), 1)
    gc, gr = np.bincount(which, c[got], m) / cnt, np.bincount(which, r[got], m) / cnt
    ec, er = c[got] - gc[which], r[got] - gr[which]
    lcc, lrr, lcr = (np.bincount(which, w, m) / cnt for w in (ec * ec, er * er, ec * er))
    line_angle = 0.5 * np.arctan2(2.0 * lcr, lcc - lrr)
    parallel = np.abs(np.cos(line_angle - angle[touch_owner])) >= np.cos(np.pi / 4)
    # and the dash on the line's own continuation (on a bend, a dash's axis meets the outer line far to the side)
    lc, lr = np.cos(line_angle), np.sin(line_angle)
    dc2, dr2 = mc[touch_owner] - c[contact], mr[touch_owner] - r[contact]
    parallel &= np.abs(dr2 * lc - dc2 * lr) <= 2.0 * width_px
    # a line in line with dashes at both of its ends (contacts farther apart than two periods) is a merged run
    lines, ends = k[contact[parallel]], np.column_stack([c[contact[parallel]], r[contact[parallel]]])
    merged = [line for line in np.unique(lines) if np.ptp(ends[lines == line], axis=0).max(initial=0.0) > 2.0 * period_px]
    take = np.r_[np.flatnonzero(np.isin(k, touch_owner[parallel])), got[parallel[which]], solid[np.isin(k[solid], merged)]]
    take = np.unique(take)
    return r[take], c[take]


def blocks(shape: tuple[int, ...], side: int, halo: int) -> Iterator[tuple[slice, slice, slice, slice]]:
    """(window rows, window cols, core rows, core cols within the window) of side x side blocks grown by `halo`."""
    h, w = shape[:2]
    for r in range(0, h, side):
        for c in range(0, w, side):
            r0, c0 = max(r - halo, 0), max(c - halo, 0)
            r1, c1 = min(r + side + halo, h), min(c + side + halo, w)
            yield (
                slice(r0, r1),
                slice(c0, c1),
                slice(r - r0, min(r + side, h) - r0),
                slice(c - c0, min(c + side, w) - c0),
            )


SETUP_THREADS = min(2, os.cpu_count() or 1)  # threads the map's set-up spreads its blocks over (OpenCV and numpy release the GIL)


def in_order(fn: Callable[[T], R], items: Iterable[T], threads: int | None = None) -> Iterator[R]:
    """fn of each item, in the items' order, on `threads` threads; at most one item per thread is in flight (each
    holds a block's temporaries), and the items are drawn in the caller's thread (a window reader need not be
    thread-safe). Blocks are independent, so the results are the same on any number of threads (default
    SETUP_THREADS)."""
    threads = SETUP_THREADS if threads is None else threads
    if threads <= 1:
        yield from map(fn, items)
        return
    with ThreadPoolExecutor(threads) as pool:
        pending: deque[Future[R]] = deque()
        for item in items:
            pending.append(pool.submit(fn, item))
            if len(pending) >= threads:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


def _ridges(classes: np.ndarray, sigma_px: float) -> dict[LineClass, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per class, the (rows, cols, Mx2 unit line normal in image u, -v) of its centre-ridge pixels in row-major
    order, computed block by block with a halo wider than the normals' smoothing (same values as whole)."""
    halo = 2 * (int(np.ceil(4 * sigma_px)) + 1) + 4  # two Gaussian blurs of radius 4 sigma and a 3x3 Sobel
    found: dict[LineClass, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {c: [] for c in LineClass}

    def block_ridges(block: tuple[slice, slice, slice, slice]) -> dict[LineClass, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        wr, wc, cr, cc = block
        win = classes[wr, wc]
        if not (win[cr, cc] >= 0).any():
            return {}
        tensor = _structure_tensor((win >= 0).astype(np.uint8) * 255, sigma_px)
        part = {}
        for c in LineClass:
            sel = (win == c) | (win == LineClass.UNKNOWN) if c != LineClass.UNKNOWN else win >= 0
            rows, cols = np.nonzero(centre_ridge(sel)[cr, cc])
            rows, cols = rows + cr.start, cols + cc.start
            normal = _normal(*(t[rows, cols] for t in tensor))  # only where a ridge is: the angle is costly
            part[c] = (rows + wr.start, cols + wc.start, normal)
        return part

    for part in in_order(block_ridges, blocks(classes.shape, 2 * BLOCK, halo)):
        for c, ridge in part.items():
            found[c].append(ridge)
    out = {}
    for c, parts in found.items():
        rows = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, np.int64)
        cols = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0, np.int64)
        normal = np.concatenate([p[2] for p in parts]) if parts else np.zeros((0, 2))
        order = np.lexsort((cols, rows))
        out[c] = (rows[order], cols[order], normal[order])
    return out


def _near(mask: np.ndarray | None, rows: np.ndarray, cols: np.ndarray, radius_px: int) -> np.ndarray:
    """True for each pixel (rows sorted, as the ridges are) within `radius_px` of the mask, block by block."""
    out = np.zeros(len(rows), bool)
    if mask is None or not len(rows) or not mask.any():
        return out
    for wr, wc, cr, cc in blocks(mask.shape, BLOCK, radius_px):
        win = mask[wr, wc]
        if not win.any():
            continue
        lo, hi = np.searchsorted(rows, [wr.start + cr.start, wr.start + cr.stop])
        idx = lo + np.flatnonzero((cols[lo:hi] >= wc.start + cc.start) & (cols[lo:hi] < wc.start + cc.stop))
        if len(idx):
            grown = disc_filter(win.astype(np.uint8), 2 * radius_px + 1, dilate=True) > 0
            out[idx] = grown[rows[idx] - wr.start, cols[idx] - wc.start]
    return out


def _table(
    shape: tuple[int, int],
    info: MapInfo,
    rows: np.ndarray,
    cols: np.ndarray,
    normal: np.ndarray,
    band_px: float | None,
    open_end: np.ndarray,
) -> NearestTable:
    """Nearest-centreline table of one class over the cells within `band_px` of its ridge (None: every cell):
    distances are to the paint's centre ridge, so a point on a marking has its offset from the middle as residual.

    Blocks are grown by more than the band, so a cell's nearest ridge pixel within the band lies in its block
    and the labelled distance transform there gives the same answer as over the whole raster."""
    h, w = shape
    world = np.vstack([np.zeros((1, 2)), info.pixel_to_world(cols, rows)])
    normal = np.vstack([[1.0, 0.0], normal])
    directory = np.zeros((-(-h // TILE), -(-w // TILE)), np.int32)
    cells = [np.zeros(TILE * TILE, np.uint8)]  # slot 0: the empty tile, its one candidate is label 0 (blocks: uint16)
    first = [np.zeros(1, np.int64)]
    candidates = [np.zeros(1, np.int32)]
    n_slots = n_cand = 1
    if len(rows):
        whole = band_px is None
        side = TILE * -(-max(h, w) // TILE) if whole else BLOCK
        halo = 0 if whole else int(np.ceil(1.05 * band_px)) + 2  # the 5x5 chamfer distance is within 2 % of L2
        starts = np.searchsorted(rows, np.arange(h + 1))  # ridge pixels of rows [a, b): starts[a]:starts[b]

        def block_tiles(block: tuple[slice, slice, slice, slice]) -> tuple[np.ndarray, np.ndarray, np.ndarray, int] | None:
            """(ridge pixels of the block, its tiles' ranks, its non-empty tiles, tiles per row) or None: no paint near."""
            wr, wc, cr, cc = block
            idx = np.arange(starts[wr.start], starts[wr.stop])
            idx = idx[(cols[idx] >= wc.start) & (cols[idx] < wc.stop)]
            if not len(idx):
                return None
            src = np.full((wr.stop - wr.start, wc.stop - wc.start), 255, np.uint8)
            src[rows[idx] - wr.start, cols[idx] - wc.start] = 0  # row-major, like OpenCV's DIST_LABEL_PIXEL labels
            dist, lab = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, cv2.DIST_MASK_5, labelType=cv2.DIST_LABEL_PIXEL)
            lab = lab[cr, cc]  # 1-based into idx
            if not whole:
                lab[dist[cr, cc] > band_px] = 0
            used = np.zeros(len(idx) + 1, bool)
            used[lab] = True
            used[0] = True  # rank 0 of every tile of the block: no marking within the band
            present = np.flatnonzero(used)
            rank = (np.cumsum(used) - 1).astype(np.min_scalar_type(len(present) - 1))
            bh, bw = lab.shape
            th, tw = -(-bh // TILE), -(-bw // TILE)
            grid = np.zeros((th * TILE, tw * TILE), rank.dtype)
            grid[:bh, :bw] = rank.take(lab)
            tiles = grid.reshape(th, TILE, tw, TILE).transpose(0, 2, 1, 3).reshape(th * tw, TILE * TILE)
            kept = np.flatnonzero(tiles.any(axis=1))
            if not len(kept):
                return None
            return np.where(present > 0, idx.take(np.maximum(present - 1, 0)) + 1, 0).astype(np.int32), tiles[kept], kept, tw

        grid_blocks = list(blocks(shape, side, halo))
        for (wr, wc, cr, cc), found in zip(grid_blocks, in_order(block_tiles, grid_blocks), strict=True):
            if found is None:
                continue
            labels, kept_tiles, kept, tw = found
            cells.append(kept_tiles.reshape(-1))
            first.append(np.full(len(kept), n_cand, np.int64))
            candidates.append(labels)
            t0r, t0c = (wr.start + cr.start) // TILE, (wc.start + cc.start) // TILE
            directory[t0r + kept // tw, t0c + kept % tw] = n_slots + np.arange(len(kept))
            n_slots += len(kept)
            n_cand += len(labels)
    cat = np.concatenate
    return NearestTable(world, normal, directory, cat(cells), cat(first), cat(candidates), np.r_[False, open_end])


@dataclass
class LaneMap:
    """Classified, cleaned marking raster of the whole map with per-class nearest tables."""

    info: MapInfo
    classes: np.ndarray  # (H, W) int8: -1 no marking, else LineClass
    stats: MapStats
    tables: dict[int, NearestTable] = field(repr=False)  # by class code: LineClass, or with_colour's codes
    band: float | None = None  # metres: cells farther from every marking of a class hold no nearest (None: all do)
    unknown: UnknownRegions | None = field(default=None, repr=False)  # where the map cannot show a marking
    yellow: np.ndarray | None = field(default=None, repr=False)  # (H, W) bool kept yellow markings (None: the map has none)
    derived: dict[Any, Any] = field(default_factory=dict, repr=False, compare=False)  # built from this map once, by key

    @property
    def mask(self) -> np.ndarray:
        """(H, W) uint8 0/255 kept markings."""
        return (self.classes >= 0).astype(np.uint8) * 255

    @classmethod
    def build(
        cls,
        marking_mask: np.ndarray,
        info: MapInfo,
        glare: np.ndarray | None = None,
        line_width_hint: float | None = None,
        clean: bool = True,
        band: float | None = None,
        unknown: np.ndarray | None = None,
        yellow: np.ndarray | None = None,
    ) -> LaneMap:
        """Clean and classify a 0/255 marking mask (the aerial extractor's) and build the tables.

        A fragment that touches suppressed glare may be a marking cut short by it: it is kept if its
        width is a marking's, whatever its length. Where a marking runs into `unknown` (map regions that
        show nothing), its end is no end: points there are matched to the line, not pulled to the end.
        `clean=False` keeps every blob (the ablation). `band` (metres) bounds the tables to the cells that
        near a marking: a query farther from every marking of its class is reported outside (memory then
        grows with the paint, not the map's area). `yellow` (0/255, the aerial extractor's yellow pixels):
        yellow components are cleaned by their own width and get their own nearest tables (class codes
        `with_colour`)."""
        res = info.resolution
        comps = _Components.of(marking_mask, glare, unknown)
        area, perim, cut = comps.area, comps.perimeter, comps.cut
        width_px = 2.0 * area / perim  # a thin strip of length L, width W: area L W, perimeter ~ 2 L
        length_px = perim / 2.0
        real = np.arange(len(area)) > 0
        is_yellow = np.zeros(len(area), bool)  # components most of whose pixels are yellow
        if yellow is not None:
            count = np.zeros(len(area))
            for r0, r1, offset, lab in comps.strips:  # lab: the strip's marking pixels in np.nonzero order
                on_yellow = yellow[r0:r1][marking_mask[r0:r1] > 0] > 0
                count += np.bincount(offset + lab[on_yellow], minlength=len(area))
            is_yellow = 2 * count > area
            is_yellow[0] = False
        w_yellow = typical_width_px(area, perim, is_yellow)
        if line_width_hint is not None:
            w_mark = line_width_hint / res
        else:  # area-weighted median width of the elongated blobs: the paint dominates by area
            w_mark = typical_width_px(area, perim, real & ~is_yellow) or w_yellow or 1.0
        w_comp = np.where(is_yellow, w_yellow or w_mark, w_mark)  # each colour is cleaned by its own width
        line_like = real & (width_px >= 0.5 * w_comp) & (width_px <= 2.0 * w_comp) & ((length_px >= 3.0 * w_comp) | cut)
        if not clean:
            line_like = real.copy()
        # lengths that are their markings': the map's edge, glare and light streaks cut lines to any length
        whole = ~comps.hidden & ~comps.edge
        split = _split_short_long(length_px[line_like & whole], length_px[line_like & ~whole])
        dashed = line_like & (length_px < split) if split is not None else np.zeros_like(line_like)
        for colour in (is_yellow, ~is_yellow):  # dashes are a pattern of their colour: a few short white pieces
            if (dashed & colour & whole).sum() < DASH_PATTERN:  # beside Duckietown's yellow dashes are no white dashes
                dashed &= ~colour
        comp_class = np.full(len(area), -1, np.int8)
        comp_class[line_like] = LineClass.SOLID
        comp_class[dashed] = LineClass.DASHED
        dash_len = period = None
        if dashed.any():
            full = dashed & whole
            dash_len = float(np.median(length_px[full] - width_px[full])) * res if full.any() else None
            ids = np.flatnonzero(dashed)
            if len(ids) > 1:  # median distance from each dash's centroid to the nearest other one
                c = np.column_stack([comps.sum_col[ids], comps.sum_row[ids]]) / area[ids, None]
                period = float(np.median(cKDTree(c).query(c, k=2)[0][:, 1])) * res
        classes = np.full(marking_mask.shape, -1, np.int8)
        for r0, r1, offset, lab in comps.strips:
            classes[r0:r1][marking_mask[r0:r1] > 0] = comp_class[offset + lab]
        if period is not None:
            typical = float(np.median(area[dashed & whole])) if (dashed & whole).any() else 0.0
            whole_dash = (comp_class == LineClass.DASHED) & (area >= 0.5 * typical)  # not a fragment: its axis is its line's
            judged = np.where(whole_dash | (comp_class == LineClass.SOLID), comp_class, -1)
            rows, cols = _ambiguous_ends(marking_mask, comps, judged, period / res, w_mark)
            classes[rows, cols] = LineClass.UNKNOWN
        n_marked = sum(len(s[3]) for s in comps.strips)
        n_kept = int(area[line_like].sum())
        stats = MapStats(
            marking_width=float(w_mark * res),
            dash_length=dash_len,
            dash_period=period,
            n_components=int(real.sum()),
            n_kept=int(line_like.sum()),
            n_dropped=int(real.sum() - line_like.sum()),
            pixels_kept=n_kept,
            pixels_dropped=n_marked - n_kept,
            yellow_width=None if w_yellow is None else w_yellow * res,
        )
        band_px = None if band is None else band / res
        radius = max(1, round(2 * w_mark))  # within two marking widths (the paint's blur) of an unknown region
        ridges = {  # per class: ridge rows, cols, normals, and whether each is near an unknown region (once per class)
            c: (rows, cols, normal, _near(unknown, rows, cols, radius))
            for c, (rows, cols, normal) in _ridges(classes, max(1.0, w_mark)).items()
        }

        def table(rows: np.ndarray, cols: np.ndarray, normal: np.ndarray, open_end: np.ndarray) -> NearestTable:
            if open_end.any():  # the structure tensor at a cut end sees the end cap: take the direction of the ridge behind it
                normal = normal.copy()
                normal[open_end] = _ridge_normals(np.column_stack([cols, rows]), np.flatnonzero(open_end), 4.0 * w_mark)
            return _table(classes.shape, info, rows, cols, normal, band_px, open_end)

        # the largest table first, while the least else is held: its build's transient sets the set-up's peak memory
        by_size = sorted(LineClass, key=lambda c: -len(ridges[c][0]))
        tables: dict[int, NearestTable] = {c: table(*ridges[c]) for c in by_size}
        kept_yellow = np.zeros(marking_mask.shape, bool)
        if is_yellow.any():
            for r0, r1, offset, lab in comps.strips:
                kept_yellow[r0:r1][marking_mask[r0:r1] > 0] = (is_yellow & (comp_class >= 0))[offset + lab]
        for colour in Colour:
            if not kept_yellow.any():  # a map without yellow: the colour codes read the plain tables
                tables.update({c + N_LINE * (1 + colour): tables[c] for c in LineClass})
                continue

            def of_colour(c: LineClass, colour: Colour = colour) -> tuple[np.ndarray, ...]:
                keep = kept_yellow[ridges[c][0], ridges[c][1]] == (colour == Colour.YELLOW)
                return tuple(a[keep] for a in ridges[c])

            anything = table(*of_colour(LineClass.UNKNOWN))
            for c in LineClass:
                # a line class this colour never has on the map (Duckietown's yellow is only dashed) tells nothing:
                # such points match every marking of their colour (merged dashes read as solid onboard, for one)
                own = of_colour(c) if c != LineClass.UNKNOWN else None
                tables[c + N_LINE * (1 + colour)] = table(*own) if own is not None and len(own[0]) else anything
        from lanebench.features.aerial import UnknownRegions

        unknown_regions = UnknownRegions(unknown, info) if unknown is not None else None
        return cls(info, classes, stats, tables, band, unknown_regions, kept_yellow if kept_yellow.any() else None)

    def nearest(
        self, pts: np.ndarray, cls: np.ndarray | LineClass, groups: ClassGroups | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(nearest marking world point Nx2, its line normal Nx2, inside-map mask) of Nx2 world points,
        each matched only within its class (UNKNOWN: against every marking; a `with_colour` code: only markings of
        that colour too); a point beyond `band` of every marking of its class is outside. Next to an open end the
        nearest point is the foot on the line's tangent (point-to-line: the marking may go on unseen).
        `groups`: class_groups(cls), when the caller asks for the same classes again and again."""
        info = self.info
        u = np.floor((pts[:, 0] - info.origin[0]) / info.resolution).astype(np.int64)
        v = np.floor(info.height - (pts[:, 1] - info.origin[1]) / info.resolution).astype(np.int64)
        inside = (u >= 0) & (u < info.width) & (v >= 0) & (v < info.height)
        u, v = np.where(inside, u, 0), np.where(inside, v, 0)
        q = np.zeros((len(pts), 2))
        n = np.zeros((len(pts), 2))
        for c, sel in class_groups(cls, len(pts)) if groups is None else groups:
            t = self.tables[c]
            lab = t.labels(v[sel], u[sel])
            inside[sel] &= lab > 0
            q[sel] = t.world[lab]
            n[sel] = t.normal[lab]
            open_end = sel[t.open_end[lab]]
            if len(open_end):
                off = np.einsum("ni,ni->n", pts[open_end] - q[open_end], n[open_end])
                q[open_end] = pts[open_end] - off[:, None] * n[open_end]
        return q, n, inside

    def distance(self, pts: np.ndarray, cls: np.ndarray) -> np.ndarray:
        """Distance (metres) of Nx2 world points to the nearest centreline of their class code (inf outside the
        map, beyond `band`, or where the class has no marking): the particle filter's likelihood field."""
        q, _, inside = self.nearest(pts, cls)
        return np.where(inside, np.hypot(pts[:, 0] - q[:, 0], pts[:, 1] - q[:, 1]), np.inf).astype(np.float32)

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
            **({"map_yellow_width_m": s.yellow_width} if s.yellow_width is not None else {}),
        }
