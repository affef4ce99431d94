"""Large maps: block-wise aerial extraction and LaneMap tables give the whole-raster answers, the tables'
memory follows the paint (not the map's area), the paper's ROI crop is exact, and the map cache is reused."""

from __future__ import annotations

import time
import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest

import lanebench.lanemap as lanemap_module
from lanebench.config import compose
from lanebench.features.aerial import AerialSettings, estimate_marking_width, extract_aerial
from lanebench.lanemap import TILE, LaneMap, LineClass, centre_ridge
from lanebench.pipeline import build_pipeline
from lanebench.point_grid import PointGrid
from lanebench.recording import MapInfo, load_recording

RES = 0.005
LANE = 0.3


def road_mask(height: int, width: int, rows: tuple[int, ...], dash_px: int = 30) -> np.ndarray:
    """Straight lines 5 px wide across a `height` x `width` map: solid on the first and last row, dashed between."""
    mask = np.zeros((height, width), np.uint8)
    for k, r in enumerate(rows):
        if k in (0, len(rows) - 1):
            mask[r - 2 : r + 3, 20 : width - 20] = 255
        else:
            for c in range(20, width - 20 - dash_px, 2 * dash_px):
                mask[r - 2 : r + 3, c : c + dash_px] = 255
    return mask


def table_bytes(lm: LaneMap) -> int:
    return sum(t.cells.nbytes + t.candidates.nbytes + t.first.nbytes + t.directory.nbytes for t in lm.tables.values())


def test_small_blocks_and_band_give_the_whole_raster_answers(handmade_recording: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rec = load_recording(handmade_recording)
    aerial = extract_aerial(rec.map_image(), rec.map_info, AerialSettings())
    whole = LaneMap.build(aerial.mask, rec.map_info, aerial.glare)
    monkeypatch.setattr(lanemap_module, "STRIP_ROWS", 50)  # many component strips, ridge and table blocks
    monkeypatch.setattr(lanemap_module, "BLOCK", 4 * TILE)
    assert len(lanemap_module._strips(aerial.mask, 50)) > 2
    band = LANE / 2
    tiled = LaneMap.build(aerial.mask, rec.map_info, aerial.glare, band=band)
    assert tiled.stats == whole.stats
    assert np.array_equal(tiled.classes, whole.classes)
    rng = np.random.default_rng(0)
    x0, x1, y0, y1 = rec.map_info.extent
    pts = np.column_stack([rng.uniform(x0 - 0.05, x1 + 0.05, 50_000), rng.uniform(y0 - 0.05, y1 + 0.05, 50_000)])
    cls = rng.integers(0, 3, len(pts)).astype(np.int8)
    q0, n0, in0 = whole.nearest(pts, cls)
    q1, n1, in1 = tiled.nearest(pts, cls)
    d = np.hypot(*(pts - q0).T)
    near = in0 & (d <= 0.97 * band - RES)  # within the band (a chamfer distance: 2 % from L2), wherever in its cell
    assert near.sum() > len(pts) // 10
    assert np.array_equal(q1[near], q0[near]) and np.array_equal(n1[near], n0[near]) and in1[near].all()
    assert not in1[in0 & (d > band + RES)].any()  # beyond the band: no marking (the field gate is a quarter lane)
    assert not in1[~in0].any()


def test_tables_hold_only_the_tiles_near_paint(monkeypatch: pytest.MonkeyPatch) -> None:
    """A 3000 x 3000 px map with three lines: tables cover the tiles within the band of them, far below the
    dense int32 tables (3 classes x 4 bytes a pixel), and the build's peak stays a few bytes per map pixel (on one
    thread: each further thread holds one more block's temporaries, a constant)."""
    monkeypatch.setattr(lanemap_module, "SETUP_THREADS", 1)
    h = w = 3000
    rows = (1400, 1460, 1520)
    mask = road_mask(h, w, rows)
    info = MapInfo(Path("big.png"), RES, (0.0, 0.0), h, w)
    band = LANE / 2
    tracemalloc.start()
    lm = LaneMap.build(mask, info, band=band)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    ridge = centre_ridge(lm.classes >= 0)
    dist = cv2.distanceTransform(np.where(ridge, 0, 255).astype(np.uint8), cv2.DIST_L2, 5)
    near = dist <= band / RES + 1
    tiles = near[: h // TILE * TILE, : w // TILE * TILE].reshape(h // TILE, TILE, w // TILE, TILE).any(axis=(1, 3))
    for c in LineClass:  # each class's tiles are within the band of all paint, plus the empty tile
        assert len(lm.tables[c].cells) <= (tiles.sum() + 1) * TILE * TILE * 2
    assert table_bytes(lm) < 0.1 * 3 * 4 * h * w
    assert peak < 8 * h * w  # classes (1 byte), the input's strips and the tables: no full-size int32 or float raster


def test_lines_cut_by_the_map_edge_do_not_move_the_solid_dashed_split() -> None:
    """Solid lines cut short by the map's edge (a large map's border, a repeated track) have lengths anywhere between
    a dash's and a line's: they are cut, like lines cut by glare, and do not decide where dashes end."""
    h, w = 300, 2700
    mask = np.zeros((h, w), np.uint8)
    mask[20:25, 100:2600] = 255  # the longest solid line
    mask[60:65, 100:1100] = 255  # solid lines 1000 px long
    mask[100:105, 1300:2300] = 255
    for c in range(100, 2500, 60):  # dashes 30 px long
        mask[140:145, c : c + 30] = 255
    for k, length in enumerate((45, 70, 110, 170, 260, 400, 600)):  # solid lines running off the left edge
        mask[180 + 15 * k : 185 + 15 * k, :length] = 255
    lm = LaneMap.build(mask, MapInfo(Path("edge.png"), RES, (0.0, 0.0), h, w))
    assert (lm.classes[60:65, 100:1100] == LineClass.SOLID).all() and (lm.classes[100:105, 1300:2300] == LineClass.SOLID).all()
    assert (lm.classes[140:145, 100:130] == LineClass.DASHED).all()
    assert lm.stats.dash_length == pytest.approx(30 * RES, rel=0.25)


def test_marking_width_from_a_sample_of_the_map_blocks(handmade_recording: Path) -> None:
    """The width estimate reads a spread sample of a large map's blocks (close to the whole map's answer), and more
    blocks while the sample shows no marking."""
    rec = load_recording(handmade_recording)
    image, settings = rec.map_image(), AerialSettings()

    def window(r0: int, r1: int, c0: int, c1: int) -> tuple[np.ndarray, None]:
        return image[r0:r1, c0:c1], None

    whole = estimate_marking_width(window, rec.map_info, LANE, settings, block=max(image.shape))
    sample = estimate_marking_width(window, rec.map_info, LANE, settings, block=64, windows=6)
    assert sample == pytest.approx(whole, rel=0.15)
    blank = np.full_like(image, 70)
    blank[300:305, 600:640] = 255  # one 5 px line in a middle block, which a sample of the 2 corner blocks misses
    only = estimate_marking_width(
        lambda r0, r1, c0, c1: (blank[r0:r1, c0:c1], None), rec.map_info, LANE, settings, block=64, windows=2
    )
    assert only == pytest.approx(5 * RES, rel=0.3)


def test_aerial_blocks_match_the_whole_image(handmade_recording: Path) -> None:
    rec = load_recording(handmade_recording)
    image, settings = rec.map_image(), AerialSettings()
    whole = extract_aerial(image, rec.map_info, settings, block=max(image.shape))
    valid = np.ones(image.shape[:2], bool)
    valid[:, :40] = False
    for kind, v in (("all valid", None), ("nodata strip", valid)):
        ref = whole if v is None else extract_aerial(image, rec.map_info, settings, v, block=max(image.shape))
        blocks = extract_aerial(image, rec.map_info, settings, v, block=128)
        assert np.array_equal(blocks.mask, ref.mask), kind
        assert np.array_equal(blocks.glare, ref.glare), kind
        assert np.array_equal(blocks.unknown.mask, ref.unknown.mask), kind
        assert np.array_equal(blocks.points, ref.points), kind


def test_point_grid_box_is_the_brute_force_box() -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(-20, 30, (20_000, 2))
    grid = PointGrid(pts, 4.0)
    for _ in range(50):
        lo = rng.uniform(-25, 30, 2)
        hi = lo + rng.uniform(0, 6, 2)
        idx = grid.in_box(lo, hi)
        inside = np.all((pts >= lo) & (pts <= hi), axis=1)
        assert np.all(np.diff(idx) > 0)
        assert np.array_equal(np.flatnonzero(inside), idx[np.all((pts[idx] >= lo) & (pts[idx] <= hi), axis=1)])


def test_point_grid_rectangle_is_the_brute_force_rectangle() -> None:
    rng = np.random.default_rng(4)
    pts = rng.uniform(-20, 30, (20_000, 2))
    grid = PointGrid(pts, 1.0)
    for _ in range(50):
        centre = np.array([*rng.uniform(-25, 30, 2), rng.uniform(-np.pi, np.pi)])
        hl, hw = rng.uniform(0.5, 4, 2)
        c, s = np.cos(centre[2]), np.sin(centre[2])
        local = (pts - centre[:2]) @ np.array([[c, -s], [s, c]])  # world -> rectangle axes
        inside = (np.abs(local[:, 0]) <= hl) & (np.abs(local[:, 1]) <= hw)
        assert np.array_equal(grid.in_rectangle(centre, hl, hw), np.flatnonzero(inside))


def test_map_cache_hit_reuses_features(handmade_recording: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import lanebench.pipeline as pipeline_module

    overrides = ["dataset=folder", f"dataset.path={handmade_recording}", f"dataset.cache_dir={tmp_path}", "localizer=robust"]
    cfg = compose(overrides)
    first = build_pipeline(cfg)
    lm = first.lanemap
    assert len(list((tmp_path / "maps").glob("*.pkl"))) == 3  # the marking width, aerial features and the LaneMap

    def fail(*args: object, **kwargs: object) -> None:
        raise AssertionError("rebuilt instead of read from the cache")

    for name in ("estimate_marking_width", "extract_aerial_windows"):
        monkeypatch.setattr(pipeline_module, name, fail)
    monkeypatch.setattr(LaneMap, "build", fail)
    again = build_pipeline(cfg)
    assert np.array_equal(again.aerial.points, first.aerial.points)
    assert np.array_equal(again.lanemap.classes, lm.classes) and again.lanemap.stats == lm.stats
    other = compose([*overrides, "extractor.aerial.glare_level=230"])
    with pytest.raises(AssertionError, match="rebuilt"):  # other settings, other key
        build_pipeline(other)


def test_geotiff_map_read_window_by_window_matches_the_whole_image(handmade_recording: Path, tmp_path: Path) -> None:
    from lanebench.features.aerial import extract_aerial_windows
    from lanebench.geotiff import read_map
    from tests.test_geotiff import write_geotiff

    rec = load_recording(handmade_recording)
    rgba = np.dstack([cv2.cvtColor(rec.map_image(), cv2.COLOR_BGR2RGB), np.full(rec.map_image().shape[:2], 255, np.uint8)])
    rgba[:, :30, 3] = 0  # a transparent edge: no ground there
    tif = write_geotiff(tmp_path / "ortho.tif", rgba, RES, tile=(64, 64), compression="zlib")
    whole_bgr, whole_valid = read_map(tif)
    whole = extract_aerial(whole_bgr, rec.map_info, AerialSettings(), whole_valid)
    window = lambda r0, r1, c0, c1: read_map(tif, (r0, c0, r1 - r0, c1 - c0))  # noqa: E731
    tiled = extract_aerial_windows(window, rec.map_info, AerialSettings(), block=160)
    assert len(whole.points) > 1000 and not whole_valid[:, :30].any()
    for name in ("mask", "glare", "points"):
        assert np.array_equal(getattr(tiled, name), getattr(whole, name)), name
    assert np.array_equal(tiled.unknown.mask, whole.unknown.mask)


def test_blocks_on_threads_come_back_in_order_with_few_in_flight() -> None:
    """in_order: the results of every item in the items' order whatever the threads finish first, with at most one
    item per thread drawn ahead (each holds a block's temporaries)."""
    drawn, done = [], []

    def items():
        for i in range(40):
            drawn.append(i)
            yield i

    def slow(i: int) -> int:
        time.sleep(0.002 * (i % 3))  # later items often finish first
        done.append(i)
        return i * i

    out = []
    for r in lanemap_module.in_order(slow, items(), threads=2):
        out.append(r)
        assert len(drawn) - len(out) <= 2
    assert out == [i * i for i in range(40)] and sorted(done) == list(range(40))
    assert list(lanemap_module.in_order(slow, range(5), threads=1)) == [0, 1, 4, 9, 16]
