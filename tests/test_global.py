"""Global search and recovery: branch and bound is exact, the whole-map search finds the true pose on a
small non-symmetric map, and a kidnapped recording is detected as lost and then recovered."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from lanebench.config import compose
from lanebench.geometry import relative
from lanebench.lanemap import LaneMap, with_colour
from lanebench.localizers import FrameInput
from lanebench.localizers.global_search import GlobalSearch, SearchWindow, branch_and_bound
from lanebench.pipeline import build_pipeline
from lanebench.recording import MapInfo
from lanebench.splice import splice_recording

RES = 0.005
LINE = 0.025
LANE = 0.30
H, W = 360, 440  # 2.2 m x 1.8 m


def bend_road() -> tuple[LaneMap, np.ndarray]:
    """A straight along +x that turns left by 90 degrees (solid outer lines, dashed centre): no symmetry."""
    mask = np.zeros((H, W), np.uint8)
    info = MapInfo(Path("bend.png"), RES, (0.0, 0.0), H, W)
    thick = round(LINE / RES)

    def px(x: float, y: float) -> tuple[int, int]:
        return round(x / RES), round(H - y / RES)

    cx, cy, radius = 1.3, 0.9, 0.5  # the bend's centre; road centre at y = 0.4 along the straight
    for off in (-LANE, LANE):
        cv2.line(mask, px(0.1, 0.4 + off), px(cx, 0.4 + off), 255, thick)
        r = round((radius - off) / RES)
        cv2.ellipse(mask, px(cx, cy), (r, r), 0, 0, 90, 255, thick)  # image angles run clockwise: the lower right quarter
    x = 0.15
    while x + 0.15 < cx:
        cv2.line(mask, px(x, 0.4), px(x + 0.15, 0.4), 255, thick)
        x += 0.30
    r = round(radius / RES)
    for a in range(0, 90, 34):
        cv2.ellipse(mask, px(cx, cy), (r, r), 0, a, min(a + 17, 90), 255, thick)
    rows, cols = np.nonzero(mask)
    return LaneMap.build(mask, info), info.pixel_to_world(cols, rows)


def view(lanemap: LaneMap, paint: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The paint (with the map's classes) a camera at `pose` sees ahead, in the vehicle frame."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    local = (paint - pose[:2]) @ np.array([[c, -s], [s, c]])
    keep = (local[:, 0] > 0.15) & (local[:, 0] < 1.1) & (np.abs(local[:, 1]) < 0.5)
    uv = np.floor(lanemap.info.world_to_pixel(paint[keep])).astype(int)
    return local[keep], lanemap.classes[uv[:, 1], uv[:, 0]].astype(np.int8)


def searcher(lanemap: LaneMap) -> GlobalSearch:
    return GlobalSearch.for_map(lanemap, sigma=0.008, gate=LANE / 4, max_range=1.25, separation=LANE / 2, road=LANE)


def test_branch_and_bound_equals_exhaustive_search() -> None:
    lanemap, paint = bend_road()
    truth = np.array([0.8, 0.4, 0.05])
    gs = searcher(lanemap)
    pts, cls = gs.thin(*view(lanemap, paint, truth))
    window = SearchWindow(truth + np.array([0.07, -0.04, 0.1]), 0.25, 0.3)
    g = gs.grids
    angles = g.angles(gs.max_range, window)
    offsets = g.offsets(pts, cls, angles)
    ranges = g.cell_range(window)
    leaves, scored = branch_and_bound(g, offsets, ranges, 0)
    a, ix, iy = np.meshgrid(np.arange(len(angles)), np.arange(*ranges[:2]), np.arange(*ranges[2:]), indexing="ij")
    a, ix, iy = (v.reshape(-1) for v in (a, ix, iy))
    on_road = g.road[0][iy, ix]  # the search places the vehicle within a lane width of a marking; so does this
    a, ix, iy = a[on_road], ix[on_road], iy[on_road]
    brute = g.score(offsets, 0, a, ix, iy)
    assert leaves[:, 3].max() == brute.max()  # the same best score, to the quantum
    assert scored < 0.5 * brute.size  # and the bound pruned most of the lattice
    best = np.flatnonzero(brute == brute.max())
    poses = g.pose(angles, a[best], ix[best], iy[best])
    assert np.hypot(*(poses[0, :2] - truth[:2])) < 2 * g.cell


def test_colour_codes_search_by_their_line_class() -> None:
    """On a map with yellow the tracker's class codes carry the colour (lanemap.with_colour): the search scores
    them by their line class, the same as the plain codes (it once indexed past its grids)."""
    lanemap, paint = bend_road()
    truth = np.array([0.75, 0.37, -0.03])
    gs = searcher(lanemap)
    pts, cls = gs.thin(*view(lanemap, paint, truth))
    plain = gs.search(pts, cls, gs.margin(len(pts), 0.999), 4)
    yellow = gs.search(pts, with_colour(cls, np.ones(len(cls), np.int8)), gs.margin(len(pts), 0.999), 4)
    assert np.array_equal(plain.poses, yellow.poses) and np.array_equal(plain.scores, yellow.scores)


def test_global_search_finds_the_true_pose_on_a_non_symmetric_map() -> None:
    lanemap, paint = bend_road()
    truth = np.array([0.75, 0.37, -0.03])  # the bend ahead is in view
    gs = searcher(lanemap)
    pts, cls = gs.thin(*view(lanemap, paint, truth))
    result = gs.search(pts, cls, gs.margin(len(pts), 0.999), 16)
    err = np.hypot(*(result.poses[0, :2] - truth[:2]))
    dyaw = abs(np.angle(np.exp(1j * (result.poses[0, 2] - truth[2]))))
    assert err < 2 * gs.grids.cell and dyaw < np.radians(2.0), (result.poses[:3], truth)
    if len(result.scores) > 1:  # any rival scores clearly worse: the map is not symmetric
        assert result.scores[1] < result.scores[0]


@pytest.fixture(scope="module")
def kidnapped(synthetic_recording: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 40-frame, 10 fps recording with the camera moved on by 0.5 m after frame 14 (odometry does not see it)."""
    return splice_recording(synthetic_recording, tmp_path_factory.mktemp("kidnap") / "rec", (0, 15), (25, 40))


def test_kidnap_recording_keeps_counting_odometry(kidnapped: Path, synthetic_recording: Path) -> None:
    odo = pd.read_csv(kidnapped / "odometry.csv")
    gt = pd.read_csv(kidnapped / "groundtruth.csv")
    step_odo = np.hypot(odo.x.diff(), odo.y.diff())
    step_gt = np.hypot(gt.x.diff(), gt.y.diff())
    assert step_gt[15] > 0.4 and step_odo[15] < 2 * step_odo[14]  # the camera jumps, odometry does not


@dataclass
class KidnapRun:
    """Per frame of a kidnapped recording: status, distance from the truth, nearest hypothesis (inf: none)."""

    statuses: list[str]
    offsets: np.ndarray
    nearest_hypothesis: np.ndarray
    recoveries: int


def drive_kidnapped(path: Path) -> KidnapRun:
    """The robust tracker with odometry over a spliced recording, from its first true pose."""
    cfg = compose(["dataset=folder", f"dataset.path={path}", "localizer=robust", "localizer.motion=odometry"])
    pipe = build_pipeline(cfg)
    rec = pipe.recording
    loc = pipe.make_localizer()
    loc.start(rec.initial_pose)
    statuses, offsets, nearest = [], [], []
    for i in range(len(rec)):
        odo = relative(rec.odometry.pose(i - 1), rec.odometry.pose(i)) if i else None
        est = loc.update(FrameInput(i, float(rec.timestamps[i]), pipe.extractor.extract(rec.image(i)), odo))
        truth = rec.groundtruth.pose(i)
        statuses.append(est.status)
        offsets.append(float(np.hypot(*(est.pose[:2] - truth[:2]))))
        h = est.view.hypotheses
        nearest.append(float(np.min(np.hypot(*(h[:, :2] - truth[:2]).T))) if h is not None and len(h) else np.inf)
    return KidnapRun(statuses, np.array(offsets), np.array(nearest), loc.recoveries)


def test_kidnapped_vehicle_is_detected_lost_and_searched_for(kidnapped: Path) -> None:
    """A jump along the lap to where the markings repeat: flagged lost at once, and the search that follows
    never claims a wrong pose and keeps the true pose among its hypotheses while the car drives on."""
    run = drive_kidnapped(kidnapped)
    claimed = np.array([s in ("ok", "degenerate") for s in run.statuses])
    assert not (claimed[15:] & (run.offsets[15:] > 0.10)).any(), run.statuses  # no wrong pose claimed after the jump
    assert all(s in ("ok", "degenerate") for s in run.statuses[:15])
    assert "lost" in run.statuses[15:17] and run.recoveries >= 1
    assert run.nearest_hypothesis[-5:].max() < 0.05, run.nearest_hypothesis  # the true pose is among the hypotheses


def test_a_jump_the_prediction_cannot_explain_is_searched_for_not_relocked_nearby(
    synthetic_recording: Path, tmp_path: Path
) -> None:
    """A jump 25 cm ahead (half a second of driving) where the view fits well right beside the dead-reckoned pose:
    the innovation test flags the frame lost. Re-locking the widened prior there took the nearest look-alike and
    claimed it for 8 frames; searched for at once, nothing wrong is claimed after the frame of the jump."""
    run = drive_kidnapped(splice_recording(synthetic_recording, tmp_path / "rec", (0, 15), (20, 40)))
    fixed = np.array([s in ("ok", "degenerate") for s in run.statuses])
    assert fixed[:15].all() and (run.offsets[:15] < 0.05).all()
    assert run.recoveries >= 1
    assert not (fixed[16:] & (run.offsets[16:] > 0.10)).any(), (run.statuses, np.round(run.offsets, 3))


def test_kidnapped_vehicle_is_recovered_within_10_frames(synthetic_recording: Path, tmp_path: Path) -> None:
    """A jump 1.7 m back, to a stretch that no other place of the map looks like (global initialisation from
    there resolves within 7 frames): lost at once, then a correct fix within 10 frames and no wrong claim."""
    run = drive_kidnapped(splice_recording(synthetic_recording, tmp_path / "rec", (25, 40), (5, 20)))
    fixed = np.array([s in ("ok", "degenerate") for s in run.statuses])
    assert fixed[:15].all() and (run.offsets[:15] < 0.05).all()
    assert run.statuses[15] == "lost" and run.recoveries == 1
    again = np.flatnonzero(fixed[16:] & (run.offsets[16:] < 0.05))
    assert len(again) and again[0] + 1 <= 10, (run.statuses, np.round(run.offsets, 3))
    assert not (fixed[15:] & (run.offsets[15:] > 0.10)).any()  # and no wrong pose claimed on the way


def test_hypotheses_learn_their_twist_at_constant_velocity(synthetic_recording: Path) -> None:
    """Searching at constant velocity, each hypothesis's motion model learns its velocity from its own fits (the
    floor texture only seeds the first step): the hypothesis at the truth moves at the car's speed."""
    cfg = compose(["dataset=folder", f"dataset.path={synthetic_recording}", "localizer=robust"])
    pipe = build_pipeline(cfg)
    rec = pipe.recording
    loc = pipe.robust(motion="constant_velocity")
    loc.start(None)
    for i in range(4):
        loc.update(FrameInput(i, float(rec.timestamps[i]), pipe.extractor.extract(rec.image(i)), None))
    assert loc.search is not None and loc.search.tracks  # still searching: the default world repeats itself
    assert all(t.motion.knows_velocity for t in loc.search.tracks)
    truth = rec.groundtruth.pose(3)
    near = min(loc.search.tracks, key=lambda t: float(np.hypot(*(t.pose[:2] - truth[:2]))))
    assert np.hypot(*(near.pose[:2] - truth[:2])) < 0.05
    speed = np.hypot(*(rec.groundtruth.pose(3)[:2] - rec.groundtruth.pose(2)[:2])) / float(rec.timestamps[3] - rec.timestamps[2])
    assert abs(near.motion.velocity[0] - speed) < 0.2 * speed, (near.motion.velocity, speed)
