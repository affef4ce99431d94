"""Global pose search: branch and bound over max-pooled likelihood grids (Olson 2009; Hess et al. 2016).

The score of a pose is the sum, over the lane points, of a likelihood grid's value at the point's
cell: the robust tracker's own per-point cost (Cauchy in the distance to the nearest marking of the
point's class, gated), turned into a gain `rho(gate) - rho(d)` and divided by the points' correlation,
so a score difference is a log-likelihood ratio in the same units as FieldRegistration's cost. The
grid cell is half a marking width (never finer than the map), the angular step the one that moves the
farthest point by one cell (Cartographer's rule). Level L of the precomputed grids holds, per cell,
the maximum of the base grid over the 2^L x 2^L cells starting there, so one lookup per point bounds
the score of every translation in that block from above; branch and bound then descends only into
blocks whose bound can still reach the best leaf found minus `margin`. With margin 0 it returns
exactly the best lattice pose an exhaustive search would; with margin > 0 every lattice pose within
`margin` of the best, from which non-maximum suppression keeps the distinct hypotheses.

The grids are built once per map and cached on the LaneMap (`LaneMap.derived`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lanebench.features.segment import grid_downsample
from lanebench.lanemap import N_LINE, LaneMap, LineClass

QUANTA = 255  # grid values are stored as uint8 (as Cartographer stores uint16): sums are exact integers
BATCH = 2048  # nodes expanded per branch-and-bound step (vectorised)
CHUNK = 1 << 22  # point lookups per vectorised scoring call (memory bound)


@dataclass(frozen=True)
class GridModel:
    """The per-point likelihood model of the grids (metres)."""

    sigma: float  # Cauchy scale of a point's distance to its marking (the search grid's, widened for the lattice)
    gate: float  # farther points count as outliers (no gain)
    correlation: float  # points per independent measurement

    def gain(self, d: np.ndarray) -> np.ndarray:
        """Log-likelihood gain of a point at distance d over an outlier, per independent measurement."""
        rho = 0.5 * np.log1p((np.minimum(d, self.gate) / self.sigma) ** 2)
        return (0.5 * np.log1p((self.gate / self.sigma) ** 2) - rho) / self.correlation


@dataclass(frozen=True)
class SearchWindow:
    """Where to search: translations within `radius_xy` of `centre` (a square), headings within `radius_yaw`."""

    centre: np.ndarray  # (3,) x, y, yaw
    radius_xy: float
    radius_yaw: float


@dataclass(frozen=True)
class SearchResult:
    """Distinct hypotheses of one search, best first, and what the search cost."""

    poses: np.ndarray  # (H, 3)
    scores: np.ndarray  # (H,) log-likelihood gain over all-outliers
    n_leaves: int  # lattice poses within the margin of the best
    n_scored: int  # nodes whose bound was evaluated (all levels)
    n_angles: int


def _pool(grid: np.ndarray, width: int) -> np.ndarray:
    """Max over the `width` x `width` block starting at each cell (zeros beyond the array), from the half-width pool."""
    h = width // 2
    out = grid.copy()
    np.maximum(out[:, :-h], grid[:, h:], out=out[:, :-h])
    res = out.copy()
    np.maximum(res[:-h], out[h:], out=res[:-h])
    return res


@dataclass
class LikelihoodGrids:
    """Multi-resolution max-pooled likelihood grids of one LaneMap (one per line class, stacked)."""

    model: GridModel
    cell: float  # metres per grid cell
    origin: np.ndarray  # world (x, y) of the lower-left corner of unpadded cell (0, 0)
    shape: tuple[int, int]  # unpadded (ny, nx): cell (iy, ix) holds world y = origin_y + (iy + 0.5) cell, x likewise
    pad: int  # cells of zero padding on each side (points beyond the map find nothing)
    levels: list[np.ndarray]  # level L: flat uint8 of the 3 stacked (NY, NX) padded class grids, 2^L pooled
    unit: float  # score per quantum
    road: list[np.ndarray]  # level L: (ny + 2^depth, nx + 2^depth) bool, some vehicle cell of the block may be used

    @property
    def depth(self) -> int:
        return len(self.levels) - 1

    @property
    def padded(self) -> tuple[int, int]:
        return self.shape[0] + 2 * self.pad + (1 << self.depth), self.shape[1] + 2 * self.pad + (1 << self.depth)

    @classmethod
    def of(
        cls,
        lanemap: LaneMap,
        model: GridModel,
        cell: float,
        max_range: float,
        unknown: np.ndarray | None = None,
        road: float | None = None,
        cautious: bool = False,
    ) -> LikelihoodGrids:
        """Grids at `cell` (a whole number of map pixels) for clouds reaching `max_range` metres; the top level
        blocks are about as wide as that reach. Map pixels in `unknown` (bool raster: saturated glare) get the
        full gain: there the map cannot rule a marking out. Or, `cautious`, the mean gain of the known road (the
        pixels within `road` of a marking): what a point dropped anywhere on the road is worth. (At the full gain,
        a wrong pose that puts its misfits in glare can outscore the truth by more than the margin; at the
        road's mean, a true pose with many points in glare can fall below it: GlobalSearch searches both.) With `road`, the
        vehicle is only placed within that many metres of some marking (a car drives in a lane). Built on first
        use and kept on the LaneMap."""
        key = ("likelihood_grids", model, round(cell, 9), round(max_range, 6), unknown is not None, road, cautious)
        if key in lanemap.derived:
            return lanemap.derived[key]
        info = lanemap.info
        f = max(1, round(cell / info.resolution))
        cell = f * info.resolution
        h, w = info.height, info.width
        ny, nx = -(-h // f), -(-w // f)
        depth = max(1, int(np.ceil(np.log2(max(max_range / cell, 2.0)))))
        pad = int(np.ceil(max_range / cell)) + 2
        NY, NX = ny + 2 * pad + (1 << depth), nx + 2 * pad + (1 << depth)
        vmax = float(model.gain(np.zeros(1))[0])
        u = (np.arange(w) + 0.5) * info.resolution + info.origin[0]
        v = info.origin[1] + (h - np.arange(h) - 0.5) * info.resolution
        base = np.zeros((3, NY, NX), np.uint8)
        rows = max(1, (1 << 20) // (w * f)) * f  # map rows per block (bounded memory on large maps)
        near = np.zeros((ny * f, nx * f), bool)
        grids = []
        for c in LineClass:
            t = lanemap.tables[c]
            g = np.zeros((ny * f, nx * f), np.uint8)  # map pixels, rows from the top
            for r0 in range(0, h, rows):
                vv, uu = np.meshgrid(np.arange(r0, min(r0 + rows, h)), np.arange(w), indexing="ij")
                lab = t.labels(vv.ravel(), uu.ravel()).reshape(vv.shape)  # 0 beyond the LaneMap's band: no marking near
                q = t.world[lab]  # nearest centreline point of this class
                d = np.hypot(q[..., 0] - u[None, :], q[..., 1] - v[r0 : r0 + rows, None])
                d[lab == 0] = np.inf
                g[r0 : r0 + len(lab), :w] = np.rint(model.gain(d) / vmax * QUANTA).astype(np.uint8)
                if c == LineClass.UNKNOWN:  # every marking
                    near[r0 : r0 + len(lab), :w] = d <= (road if road is not None else np.inf)
            grids.append(g)
        for c, g in zip(LineClass, grids, strict=True):
            if unknown is not None and cautious:
                known = np.zeros_like(near)
                known[:h, :w] = ~unknown
                known &= near
                g[:h, :w][unknown] = np.rint(g[known].mean()) if known.any() else 0
            elif unknown is not None:
                g[:h, :w][unknown] = QUANTA
            pooled = g.reshape(ny, f, nx, f).max(axis=(1, 3))[::-1]  # to the cell; rows now run along +y
            base[int(c), pad : pad + ny, pad : pad + nx] = pooled
        levels = [base]
        for level in range(1, depth + 1):
            levels.append(np.stack([_pool(levels[-1][k], 1 << level) for k in range(3)]))
        allowed = np.zeros((ny + (1 << depth), nx + (1 << depth)), np.uint8)
        allowed[:ny, :nx] = near.reshape(ny, f, nx, f).max(axis=(1, 3))[::-1]
        road_levels = [allowed]
        for level in range(1, depth + 1):
            road_levels.append(_pool(road_levels[-1], 1 << level))
        origin = np.array([info.origin[0], info.origin[1] + h * info.resolution - ny * cell])
        flat = [lv.reshape(-1) for lv in levels]
        grids = cls(model, cell, origin, (ny, nx), pad, flat, vmax / QUANTA, [r > 0 for r in road_levels])
        lanemap.derived[key] = grids
        return grids

    # ------------------------------------------------------------------ scoring

    def angles(self, max_range: float, window: SearchWindow | None) -> np.ndarray:
        """Headings to try: the step moves a point at `max_range` by at most one cell."""
        step = float(np.arccos(1.0 - self.cell**2 / (2.0 * max_range**2)))
        if window is None:
            n = int(np.ceil(2 * np.pi / step))
            return np.arange(n) * (2 * np.pi / n)
        k = int(np.ceil(window.radius_yaw / step))
        return window.centre[2] + np.arange(-k, k + 1) * step

    def offsets(self, points: np.ndarray, classes: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """(A, N) flat index of every point's cell for a vehicle at cell (0, 0), per heading."""
        NY, NX = self.padded
        c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
        x = c * points[None, :, 0] - s * points[None, :, 1]
        y = s * points[None, :, 0] + c * points[None, :, 1]
        kx = np.floor(x / self.cell + 0.5).astype(np.int64) + self.pad
        ky = np.floor(y / self.cell + 0.5).astype(np.int64) + self.pad
        line = np.asarray(classes, np.int64) % N_LINE  # the grids are per line class: a colour code searches its line class
        return line[None, :] * (NY * NX) + ky * NX + kx

    def score(self, offsets: np.ndarray, level: int, a: np.ndarray, ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
        """Integer score (quanta) at `level` of the nodes (heading index a, cell ix, iy): an upper bound of every
        translation in the node's block, exact at level 0."""
        grid = self.levels[level]
        NX = self.padded[1]
        out = np.empty(len(a), np.int64)
        step = max(1, CHUNK // max(offsets.shape[1], 1))
        for i in range(0, len(a), step):
            sl = slice(i, i + step)
            idx = offsets[a[sl]] + (iy[sl] * NX + ix[sl])[:, None]
            out[sl] = grid.take(idx).sum(axis=1, dtype=np.int64)
        return out

    def cell_range(self, window: SearchWindow | None) -> tuple[int, int, int, int]:
        """[ix0, ix1) x [iy0, iy1) of the vehicle cells to search (inside the map, and the window)."""
        ny, nx = self.shape
        if window is None:
            return 0, nx, 0, ny
        lo = np.floor((window.centre[:2] - window.radius_xy - self.origin) / self.cell).astype(int)
        hi = np.ceil((window.centre[:2] + window.radius_xy - self.origin) / self.cell).astype(int)
        return max(0, lo[0]), min(nx, hi[0]), max(0, lo[1]), min(ny, hi[1])

    def pose(self, angles: np.ndarray, a: np.ndarray, ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
        """World poses (M, 3) of lattice nodes (the vehicle at the centre of its cell)."""
        x = self.origin[0] + (ix + 0.5) * self.cell
        y = self.origin[1] + (iy + 0.5) * self.cell
        return np.column_stack([x, y, np.angle(np.exp(1j * angles[a]))])


def branch_and_bound(
    grids: LikelihoodGrids, offsets: np.ndarray, ranges: tuple[int, int, int, int], margin_q: int
) -> tuple[np.ndarray, int]:
    """All level-0 lattice nodes (rows a, ix, iy, score) scoring at least best - margin_q, and the number of
    nodes scored. Best-first in batches: the highest bounds are expanded first, so the best leaf is found
    early and every block whose bound falls below best - margin_q is cut with all its leaves."""
    ix0, ix1, iy0, iy1 = ranges
    top = grids.depth
    n_angles = offsets.shape[0]
    step = 1 << top
    gx, gy = np.meshgrid(np.arange(ix0, ix1, step), np.arange(iy0, iy1, step), indexing="ij")
    a = np.repeat(np.arange(n_angles), gx.size)
    ix = np.tile(gx.reshape(-1), n_angles)
    iy = np.tile(gy.reshape(-1), n_angles)
    on = grids.road[top][iy, ix]
    a, ix, iy = a[on], ix[on], iy[on]
    level = np.full(len(a), top, np.int64)
    s = grids.score(offsets, top, a, ix, iy)
    scored = len(a)
    leaves: list[np.ndarray] = []
    best = -1
    while len(a):
        keep = s >= best - margin_q
        a, ix, iy, level, s = a[keep], ix[keep], iy[keep], level[keep], s[keep]
        if not len(a):
            break
        pick = np.argpartition(-s, BATCH)[:BATCH] if len(a) > BATCH else np.arange(len(a))
        rest = np.ones(len(a), bool)
        rest[pick] = False
        pa, pix, piy, plev = a[pick], ix[pick], iy[pick], level[pick]
        a, ix, iy, level, s = a[rest], ix[rest], iy[rest], level[rest], s[rest]
        new = [[], [], [], [], []]
        for lv in np.unique(plev):
            m = plev == lv
            half = 1 << (int(lv) - 1)
            ca = np.repeat(pa[m], 4)
            cx = np.repeat(pix[m], 4) + np.tile([0, half, 0, half], int(m.sum()))
            cy = np.repeat(piy[m], 4) + np.tile([0, 0, half, half], int(m.sum()))
            inside = (cx < ix1) & (cy < iy1)
            inside[inside] = grids.road[int(lv) - 1][cy[inside], cx[inside]]
            ca, cx, cy = ca[inside], cx[inside], cy[inside]
            cs = grids.score(offsets, int(lv) - 1, ca, cx, cy)
            scored += len(ca)
            if lv == 1:
                leaves.append(np.column_stack([ca, cx, cy, cs]))
                if len(cs):
                    best = max(best, int(cs.max()))
            else:
                for lst, val in zip(new, (ca, cx, cy, np.full(len(ca), lv - 1), cs), strict=True):
                    lst.append(val)
        if new[0]:
            a, ix, iy, level, s = (np.concatenate([old, *add]) for old, add in zip((a, ix, iy, level, s), new, strict=True))
    out = np.concatenate(leaves) if leaves else np.zeros((0, 4), np.int64)
    return out[out[:, 3] >= best - margin_q], scored


def suppress(poses: np.ndarray, scores: np.ndarray, radius: float, lever: float, limit: int) -> np.ndarray:
    """Indices of the distinct maxima, best first: a pose within `radius` of a kept one (heading counted as the
    displacement it causes `lever` metres away) is the same hypothesis. At most `limit`."""
    order = np.argsort(-scores, kind="stable")
    p = poses[order]
    alive = np.ones(len(p), bool)
    kept: list[int] = []
    while alive.any() and len(kept) < limit:
        i = int(np.flatnonzero(alive)[0])
        kept.append(int(order[i]))
        dyaw = np.abs(np.angle(np.exp(1j * (p[:, 2] - p[i, 2]))))
        alive &= np.hypot(p[:, 0] - p[i, 0], p[:, 1] - p[i, 1]) + lever * dyaw >= radius
    return np.array(kept, np.int64)


@dataclass
class GlobalSearch:
    """Finds the distinct (x, y, yaw) hypotheses of a lane cloud on one LaneMap, best first."""

    lanemap: LaneMap
    model: GridModel
    cell: float  # search grid cell (metres)
    spacing: float  # the cloud is thinned to one point per `spacing` square before searching
    max_range: float  # farthest point any cloud may have (metres): the BEV's reach
    separation: float  # poses closer than this are one hypothesis (metres)
    unknown: np.ndarray | None = None  # bool map raster of regions without information (glare)
    road: float | None = None  # the vehicle stays within this many metres of a marking (None: anywhere)

    def __post_init__(self) -> None:
        self.grids = LikelihoodGrids.of(self.lanemap, self.model, self.cell, self.max_range, self.unknown, self.road)
        self.cautious = (
            None
            if self.unknown is None
            else LikelihoodGrids.of(self.lanemap, self.model, self.cell, self.max_range, self.unknown, self.road, True)
        )

    @classmethod
    def for_map(
        cls,
        lanemap: LaneMap,
        sigma: float,
        gate: float,
        max_range: float,
        separation: float,
        unknown: np.ndarray | None = None,
        road: float | None = None,
    ) -> GlobalSearch:
        """The search on a map, everything from its paint: grid cell half a marking width (a whole number of map
        pixels), one point per marking width (independent measurements: correlation 1), the field's Cauchy
        scale `sigma` widened by half a cell (the farthest a lattice pose lies from the truth)."""
        w, res = lanemap.stats.marking_width, lanemap.info.resolution
        cell = max(1, round(w / 2 / res)) * res
        model = GridModel(float(np.hypot(sigma, cell / 2)), gate, 1.0)
        return cls(lanemap, model, cell, w, max_range, separation, unknown, road)

    def thin(self, points: np.ndarray, classes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The cloud as the search scores it: one point (and its class) per `spacing` square."""
        return grid_downsample(points, np.asarray(classes, np.int8), self.spacing)

    def margin(self, n_points: int, probability: float) -> float:
        """Score margin below the best that may still hold the truth: the log-odds at which the best would be
        trusted at `probability`, plus what the lattice can cost `n_points` points (half a cell off each)."""
        loss = float(self.model.gain(np.zeros(1))[0] - self.model.gain(np.array([self.cell / 2]))[0])
        return float(np.log(probability / (1 - probability))) + n_points * loss

    def search(
        self, points: np.ndarray, classes: np.ndarray, margin: float, limit: int, window: SearchWindow | None = None
    ) -> SearchResult:
        """Distinct hypotheses scoring within `margin` (log-likelihood) of the best, at most `limit`, in the window
        (None: the whole map, every heading) for an already thinned cloud (vehicle frame, within `max_range`).
        On a map with unknown regions, the union of the searches with them at the full gain and at the road's
        mean (at most `limit` each; a pose both find is kept once, with its full-gain score)."""
        reach = float(np.sqrt((points**2).sum(axis=1).max())) if len(points) else 0.0
        if not len(points) or reach > self.max_range + 1e-9:
            raise ValueError(f"a cloud of {len(points)} points reaching {reach:.3f} m (search built for {self.max_range:.3f} m)")
        lever = float(np.sqrt(np.mean((points**2).sum(axis=1))))
        results = [self._search(g, points, classes, margin, limit, window, lever) for g in (self.grids, self.cautious) if g]
        poses, scores = results[0].poses, results[0].scores
        for r in results[1:]:
            both = np.concatenate([poses, r.poses])
            order = np.r_[np.full(len(poses), np.inf), r.scores]  # the first search's hypotheses stay
            keep = np.sort(suppress(both, order, self.separation, lever, len(both)))
            poses, scores = both[keep], np.r_[scores, r.scores][keep]
        return SearchResult(
            poses, scores, sum(r.n_leaves for r in results), sum(r.n_scored for r in results), results[0].n_angles
        )

    def _search(
        self,
        g: LikelihoodGrids,
        points: np.ndarray,
        classes: np.ndarray,
        margin: float,
        limit: int,
        window: SearchWindow | None,
        lever: float,
    ) -> SearchResult:
        """One branch-and-bound search on grids `g`, then non-maximum suppression."""
        angles = g.angles(self.max_range, window)
        offsets = g.offsets(points, classes, angles)
        ranges = g.cell_range(window)
        if ranges[0] >= ranges[1] or ranges[2] >= ranges[3]:
            return SearchResult(np.zeros((0, 3)), np.zeros(0), 0, 0, len(angles))
        leaves, scored = branch_and_bound(g, offsets, ranges, int(np.floor(margin / g.unit)))
        poses = g.pose(angles, leaves[:, 0], leaves[:, 1], leaves[:, 2])
        scores = leaves[:, 3] * g.unit
        keep = suppress(poses, scores, self.separation, lever, limit)
        return SearchResult(poses[keep], scores[keep], len(leaves), scored, len(angles))
