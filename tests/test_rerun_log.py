"""RunLogger writes a verifiable .rrd with the documented entities, checked with the `rerun rrd` CLI."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rerun as rr

from lanebench.camera import BevSpec
from lanebench.rerun_log import STATUS_COLORS, FrameLog, RunLogger, _subsample, ellipse, status_color, summary_markdown

N_FRAMES = 5
EXTENT = (-2.0, 2.0, -1.5, 1.5)


def _rerun_cli() -> str | None:
    """The rerun CLI next to the running interpreter, else on PATH."""
    local = Path(sys.executable).parent / "rerun"
    return str(local) if local.exists() else shutil.which("rerun")


RERUN = _rerun_cli()
needs_cli = pytest.mark.skipif(RERUN is None, reason="rerun CLI not found next to sys.executable or on PATH")


def _rrd(*args: str | Path) -> str:
    """Run `rerun rrd ...` and return stdout (fails the test on a non-zero exit)."""
    assert RERUN is not None
    res = subprocess.run([RERUN, "rrd", *map(str, args)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, f"rerun rrd {' '.join(map(str, args))} failed:\n{res.stdout}\n{res.stderr}"
    return res.stdout


def _entities(path: Path) -> set[str]:
    """Entity paths of all chunks in the file (`rerun rrd print` prints one line per chunk)."""
    out = set()
    for line in _rrd("print", path).splitlines():
        if line.startswith("Chunk(") and " - /" in line:
            out.add(line.split(" - ")[1].strip())
    return out


def _rows(path: Path, entity: str) -> list[dict[str, str]]:
    """Rows (column name -> printed cell) of every chunk of one entity, from `rerun rrd print -vvv`."""
    rows: list[dict[str, str]] = []
    header: list[str] = []
    for line in _rrd("print", "-vvv", "--entity", entity, path).splitlines():
        cells = [c.strip() for c in line.strip(" │").split("┆")]
        if cells[0] == "RowId":
            header = cells
        elif cells[0].startswith("row_") and header:
            rows.append(dict(zip(header, cells, strict=False)))
    return rows


def _frames(path: Path, entity: str) -> list[int]:
    """Sorted `frame` timeline values of an entity's temporal rows."""
    return sorted(int(r["frame"]) for r in _rows(path, entity) if r.get("frame", "").lstrip("-").isdigit())


def _frame_log(i: int, rng: np.random.Generator) -> FrameLog:
    """A small synthetic frame: a pose on a circle, a few hundred points, tiny images."""
    th = 0.3 * i
    gt = np.array([math.cos(th), math.sin(th), th + math.pi / 2])
    est = gt + np.array([0.01, -0.01, 0.005])
    src = np.column_stack([rng.uniform(0.15, 1.5, 300), rng.choice([-0.17, 0.17], 300)])
    c, s = math.cos(est[2]), math.sin(est[2])
    mask = np.zeros((27, 30), np.uint8)
    mask[:, 10:12] = 255
    return FrameLog(
        frame=i,
        timestamp=0.1 * i,
        image_bgr=rng.integers(0, 255, (48, 64, 3), dtype=np.uint8),
        bev_bgr=rng.integers(0, 255, (27, 30, 3), dtype=np.uint8),
        lane_mask=mask,
        source_vehicle=src,
        aligned_world=src @ np.array([[c, s], [-s, c]]) + est[:2],
        roi_world=rng.uniform(-1, 1, (800, 2)),
        roi_polygon=np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]) + est[:2],
        initial_guesses=est + rng.normal(0, 0.05, (5, 3)),
        estimate=est,
        groundtruth=None if i == 2 else gt,
        scalars={
            "nn_rmse_m": 0.01 * i,
            "nn_rmse_px": 2.0 * i,
            "position_error_m": 0.014,
            "heading_error_deg": float("nan") if i == 1 else 0.3,
            "time_ms/icp": 9.0,
            "never_finite": float("nan"),
            "missing": None,
        },
        flags={"failed": i == 3, "lane_flip": False},
    )


@pytest.fixture(scope="module")
def run_rrd(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rrd") / "run.rrd"
    rng = np.random.default_rng(0)
    cloud = rng.uniform(-2, 2, (3000, 2))
    aerial = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
    with RunLogger(
        path,
        map_cloud_world=cloud,
        map_image_bgr=aerial,
        map_extent=EXTENT,
        recording_name="unit-test",
        max_map_points=1000,
        trajectory_block=2,
    ) as log:
        for i in range(N_FRAMES):
            log.log_frame(_frame_log(i, rng))
    return path


EXPECTED = {
    "/world",
    "/world/map/cloud",
    "/world/map/image",
    "/world/roi/cloud",
    "/world/roi/box",
    "/world/aligned",
    "/world/initial_guesses",
    "/world/estimate",
    "/world/groundtruth",
    "/world/trajectory/estimate/recent",
    "/world/trajectory/estimate/history",
    "/world/trajectory/groundtruth/recent",
    "/world/trajectory/groundtruth/history",
    "/camera/image",
    "/bev",
    "/bev/image",
    "/bev/mask",
    "/vehicle",
    "/vehicle/source",
    "/vehicle/heading",
    "/metrics/nn_rmse_m",
    "/metrics/nn_rmse_px",
    "/metrics/position_error_m",
    "/metrics/heading_error_deg",
    "/metrics/time_ms/icp",
    "/flags/failed",
    "/flags/lane_flip",
}


@needs_cli
def test_file_verifies(run_rrd: Path) -> None:
    assert run_rrd.stat().st_size > 0
    _rrd("verify", run_rrd)


@needs_cli
def test_expected_entities_and_blueprint(run_rrd: Path) -> None:
    found = _entities(run_rrd)
    assert not EXPECTED - found, f"missing: {sorted(EXPECTED - found)}"
    assert "/metrics/never_finite" not in found and "/metrics/missing" not in found
    assert "/viewport" in found and "/time_panel" in found  # the default blueprint is in the file


@needs_cli
def test_frame_timeline_counts(run_rrd: Path) -> None:
    frames = list(range(N_FRAMES))
    for entity in ("/camera/image", "/world/aligned", "/world/estimate", "/metrics/nn_rmse_m", "/flags/failed"):
        assert _frames(run_rrd, entity) == frames, entity
    assert _frames(run_rrd, "/metrics/heading_error_deg") == [0, 2, 3, 4]  # NaN skipped
    # Ground truth unknown at frame 2: the arrow is cleared there, the trail skips it.
    assert _frames(run_rrd, "/world/groundtruth") == frames
    assert _frames(run_rrd, "/world/trajectory/groundtruth/recent") == [0, 1, 3, 4]
    # trajectory_block=2: history is re-logged every second pose only.
    assert _frames(run_rrd, "/world/trajectory/estimate/history") == [2, 4]
    time_cells = [r["time"] for r in _rows(run_rrd, "/world/estimate")]
    assert all(c.startswith("P") for c in time_cells) and time_cells[-1] == "PT0.4S", time_cells  # ISO-8601 durations


@needs_cli
def test_map_is_static_and_mirrored(run_rrd: Path) -> None:
    cloud = _rows(run_rrd, "/world/map/cloud")
    assert len(cloud) == 1 and "frame" not in cloud[0]  # static, logged once
    world = _rows(run_rrd, "/world")  # y mirror: world y up is screen up in the 2-D map view
    assert [r["Transform3D:mat3x3"] for r in world] == ["[[1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0]]"]
    # Aerial image 80x60 px over a 4 x 3 m extent: pixel corner (0, 0) at (x_min, y_max), rows going -y.
    placed = [r for r in _rows(run_rrd, "/world/map/image") if "Transform3D:translation" in r]
    assert placed[0]["Transform3D:translation"] == "[[-2.0, 1.5, 0.0]]"
    assert placed[0]["Transform3D:mat3x3"] == "[[0.05, 0.0, 0.0, 0.0, -0.05, 0.0, 0.0, 0.0, 1.0]]"


@needs_cli
def test_bev_spec_and_epoch_timestamps(tmp_path: Path) -> None:
    path = tmp_path / "bev.rrd"
    rng = np.random.default_rng(1)
    log = RunLogger(path, map_cloud_world=rng.uniform(-1, 1, (50, 2)), map_image_bgr=None, map_extent=EXTENT, bev_spec=BevSpec())
    for i in range(2):
        f = _frame_log(i, rng)
        f.timestamp = 1.7e9 + i
        f.image_bgr = f.bev_bgr = f.lane_mask = None  # not logged this frame
        f.roi_world = np.column_stack([f.roi_world, np.zeros(len(f.roi_world))])  # Nx3, z dropped
        f.initial_guesses = np.zeros((0, 3))
        f.source_vehicle = f.aligned_world = np.zeros((0, 2))
        log.log_frame(f)
    log.close()
    log.close()  # idempotent
    _rrd("verify", path)
    found = _entities(path)
    assert "/world/map/image" not in found and "/camera/image" not in found
    assert _rows(path, "/world/estimate")[0]["time"].startswith("2023-11-14T22:13:20")
    with pytest.raises(RuntimeError):
        log.log_frame(_frame_log(2, rng))


def test_rejects_bad_shapes(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    with RunLogger(tmp_path / "s.rrd", map_cloud_world=np.zeros((0, 2)), map_image_bgr=None, map_extent=EXTENT) as log:
        f = _frame_log(0, rng)
        f.initial_guesses = np.zeros((4, 2))  # (x, y) without yaw
        with pytest.raises(ValueError, match="Kx3"):
            log.log_frame(f)
        f = _frame_log(0, rng)
        f.roi_world = np.zeros((5, 4))
        with pytest.raises(ValueError, match="Nx2"):
            log.log_frame(f)


def test_subsample_caps_reproducibly() -> None:
    pts = np.arange(20_000, dtype=np.float32).reshape(-1, 2)
    a, b = _subsample(pts, 1000, seed=3), _subsample(pts, 1000, seed=3)
    assert a.shape == (1000, 2) and np.array_equal(a, b) and np.all(np.diff(a[:, 0]) > 0)  # original order kept
    assert _subsample(pts, 0) is pts and _subsample(pts, 50_000) is pts


def test_rejects_bad_extent(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="map_extent"):
        RunLogger(tmp_path / "x.rrd", map_cloud_world=np.zeros((0, 2)), map_image_bgr=None, map_extent=(1.0, 0.0, 0.0, 1.0))


def _packed(rgb: tuple[int, ...], alpha: int = 255) -> int:
    """A colour as Rerun stores it: 0xRRGGBBAA."""
    r, g, b = rgb[:3]
    return (r << 24) | (g << 16) | (b << 8) | alpha


def _cells(path: Path, entity: str, column: str) -> dict[int, Any]:
    """frame -> value of one column of an entity's temporal rows, read back with rerun's chunk reader."""
    from rerun.chunk import RrdReader

    out: dict[int, Any] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        if str(chunk.entity_path) != entity or chunk.is_static:
            continue
        cols = chunk.to_record_batch().to_pydict()
        for frame, value in zip(cols.get("frame", []), cols.get(column, []), strict=False):
            if value is not None:
                out[int(frame)] = value
    return out


STATUSES = ["ok", "flagged", "lost", "no_such_status"]
COVARIANCE = np.array([[0.04, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.001]])  # 2-sigma: 0.4 m along x, 0.2 m along y


@pytest.fixture(scope="module")
def uncertainty_rrd(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Frames with statuses, a covariance on the first two, hypotheses on the first, particles on the second."""
    path = tmp_path_factory.mktemp("rrd") / "uncertainty.rrd"
    rng = np.random.default_rng(4)
    with RunLogger(path, map_cloud_world=np.zeros((0, 2)), map_image_bgr=None, map_extent=EXTENT, max_particles=10) as log:
        for i, status in enumerate(STATUSES):
            f = _frame_log(i, rng)
            f.status = status
            f.flags = {"failed": status != "ok", "lane_flip": i == 3}
            f.covariance = COVARIANCE if i < 2 else None
            if i == 0:
                f.hypotheses = np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 1.0], [1.0, -0.5, 2.0]])
                f.hypothesis_weights = np.array([0.5, 0.25, 0.0])
            if i == 1:
                f.particles = rng.normal(0, 0.3, (200, 3))
            log.log_frame(f)
    return path


@needs_cli
def test_estimate_and_trail_take_the_status_colour(uncertainty_rrd: Path) -> None:
    colors = _cells(uncertainty_rrd, "/world/estimate", "Arrows2D:colors")
    expected = [_packed(status_color(s)) for s in STATUSES]
    assert [colors[i][0] for i in range(len(STATUSES))] == expected
    assert expected[3] == _packed(STATUS_COLORS["flagged"])  # an unknown status shows as flagged
    assert len(set(STATUS_COLORS.values())) == len(STATUS_COLORS)  # one colour per status
    # The trail: one strip per run of equal colour (frames 2 and 3 differ, frame 3 is flagged like frame 1) ...
    strips = _cells(uncertainty_rrd, "/world/trajectory/estimate/recent", "LineStrips2D:colors")
    assert strips[3] == [_packed(status_color(s)) for s in STATUSES[1:]]
    # ... and a dot at every non-ok pose.
    dots = _cells(uncertainty_rrd, "/world/trajectory/estimate/recent", "Points2D:colors")
    assert dots[3] == [_packed(status_color(s)) for s in STATUSES[1:]]


@needs_cli
def test_covariance_hypotheses_and_particles(uncertainty_rrd: Path) -> None:
    rings = _cells(uncertainty_rrd, "/world/estimate/covariance", "LineStrips2D:strips")
    assert sorted(rings) == [0, 1]
    est = _cells(uncertainty_rrd, "/world/estimate", "Arrows2D:origins")
    ring = np.array(rings[1][0]) - np.array(est[1][0])
    assert np.allclose(np.abs(ring).max(axis=0), [0.4, 0.2], atol=1e-3)  # 2-sigma half-axes
    cleared = _frames(uncertainty_rrd, "/world/estimate/covariance")
    assert cleared == [0, 1, 2, 3]  # drawn, then cleared once absent

    alphas = [c & 0xFF for c in _cells(uncertainty_rrd, "/world/hypotheses", "Arrows2D:colors")[0]]
    assert alphas == [255, 158, 60]  # weights 0.5 / 0.25 / 0 scaled by the largest
    radii = _cells(uncertainty_rrd, "/world/hypotheses", "Arrows2D:radii")[0]
    assert radii[0] < radii[1] < radii[2] < 0  # UI points, widest for the best

    particles = _cells(uncertainty_rrd, "/world/particles", "Points2D:positions")
    assert sorted(particles) == [1] and len(particles[1]) == 10  # capped by max_particles
    assert _frames(uncertainty_rrd, "/world/particles") == [1, 2, 3]


@needs_cli
def test_events_mark_flags_and_statuses(uncertainty_rrd: Path, run_rrd: Path) -> None:
    assert _frames(uncertainty_rrd, "/events/failed") == [1, 2, 3]
    assert _frames(uncertainty_rrd, "/events/lane_flip") == [3]
    assert _frames(uncertainty_rrd, "/events/flagged") == [1]
    assert _frames(uncertainty_rrd, "/events/lost") == [2]
    assert _frames(uncertainty_rrd, "/events/no_such_status") == [3]
    # Markers sit on the first series of the first tab that has a value: position_error_m here.
    assert list(_cells(uncertainty_rrd, "/events/failed", "Scalars:scalars").values()) == [[0.014]] * 3
    styles = [r for r in _rows(uncertainty_rrd, "/events/failed") if "SeriesPoints:markers" in r]
    assert styles and styles[0]["SeriesPoints:markers"] == f"[{rr.components.MarkerShape.Cross.value}]"
    # Callers that pass none of the optional fields get none of their entities.
    found = _entities(run_rrd)
    assert not {"/world/particles", "/world/hypotheses", "/world/estimate/covariance"} & found
    assert "/summary" in found and _frames(run_rrd, "/summary") == list(range(N_FRAMES))


def test_summary_text() -> None:
    f = _frame_log(3, np.random.default_rng(5))
    f.status, f.text = "degenerate", {"hypotheses": 4, "note": "along a straight"}
    text = summary_markdown(f)
    assert "**frame 3**" in text and "status **degenerate**" in text and "**failed**" in text
    assert "position error 0.014 m" in text and "NN RMSE 6 px" in text and "heading 0.3 deg" in text
    assert "hypotheses: 4" in text and "note: along a straight" in text


def test_ellipse_follows_the_covariance() -> None:
    c, s = math.cos(0.5), math.sin(0.5)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    ring = ellipse(np.array([1.0, 2.0]), rot @ COVARIANCE @ rot.T)
    d = ring - [1.0, 2.0]
    r = np.hypot(d[:, 0], d[:, 1])
    assert ring.shape == (65, 2) and np.allclose(ring[0], ring[-1])  # closed
    assert r.max() == pytest.approx(0.4, abs=1e-3) and r.min() == pytest.approx(0.2, abs=2e-3)
    far = d[np.argmax(r)]
    assert abs(abs(math.atan2(far[1], far[0])) % math.pi - 0.5) < 0.05  # long axis turned by 0.5 rad
    with pytest.raises(ValueError, match="3x3"):
        ellipse(np.zeros(2), np.eye(2))
    with pytest.raises(ValueError, match="positive semi-definite"):
        ellipse(np.zeros(2), np.diag([1.0, -1.0, 1.0]))


def test_rejects_bad_hypothesis_weights(tmp_path: Path) -> None:
    with RunLogger(tmp_path / "h.rrd", map_cloud_world=np.zeros((0, 2)), map_image_bgr=None, map_extent=EXTENT) as log:
        f = _frame_log(0, np.random.default_rng(6))
        f.hypotheses, f.hypothesis_weights = np.zeros((3, 3)), np.array([1.0, -1.0, 0.0])
        with pytest.raises(ValueError, match="hypothesis_weights"):
            log.log_frame(f)


@needs_cli
def test_image_every_logs_fewer_images(tmp_path: Path) -> None:
    """image_every=3: camera, BEV and mask images on frames 0 and 3 only; poses and metrics on every frame."""
    path = tmp_path / "sparse.rrd"
    rng = np.random.default_rng(1)
    cloud = rng.uniform(-2, 2, (100, 2))
    with RunLogger(path, map_cloud_world=cloud, map_image_bgr=None, map_extent=EXTENT, image_every=3) as log:
        for i in range(N_FRAMES):
            log.log_frame(_frame_log(i, rng))
    for entity in ("/camera/image", "/bev/image", "/bev/mask"):
        assert _frames(path, entity) == [0, 3], entity
    assert _frames(path, "/world/estimate") == list(range(N_FRAMES))
    with pytest.raises(ValueError, match="image_every"):
        RunLogger(tmp_path / "bad.rrd", map_cloud_world=np.zeros((1, 2)), map_image_bgr=None, map_extent=EXTENT, image_every=0)
