"""The robust tracker's parts against truth: line classes, the covariance on a straight, fusion with the
prior, MAP selection against a dash-period slip, the per-frame pitch estimate, and a short end-to-end
run that the paper localizer cannot match."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pandas as pd
import pytest

from lanebench.app import run
from lanebench.camera import BevSpec, Camera, Intrinsics, Mount
from lanebench.config import compose
from lanebench.errors import ConfigError
from lanebench.features.aerial import AerialSettings, extract_aerial
from lanebench.features.bev_motion import BevMotion
from lanebench.features.mount import MountModel
from lanebench.features.segment import grid_downsample
from lanebench.geometry import compose as compose_pose
from lanebench.geometry import relative, transform_points
from lanebench.lanemap import LaneMap, LineClass, _split_short_long
from lanebench.localizers import FrameInput
from lanebench.localizers.motion import Motion, MotionModel, MotionNoise, TextureStep, propagate, step_covariance
from lanebench.pipeline import build_pipeline
from lanebench.recent import Recent
from lanebench.recording import MapInfo
from lanebench.registration.field import FieldRegistration, FieldSettings, Prior, map_settings, point_cell

RES = 0.005
LINE = 0.025
LANE = 0.30
DASH, GAP = 0.15, 0.15
H, W = 400, 1600  # 8 m x 2 m of straight road along +x


def straight_road(dashes: bool = True, missing_dash: float | None = None) -> tuple[LaneMap, np.ndarray]:
    """A straight two-lane road along +x (solid at y = +-LANE, dashed centre at y = 0) and its paint cloud."""
    mask = np.zeros((H, W), np.uint8)
    info = MapInfo(Path("road.png"), RES, (0.0, -1.0), H, W)

    def row(y: float) -> int:
        return round(H - (y - info.origin[1]) / RES - 0.5)

    half = int(LINE / RES / 2)
    for y in (-LANE, LANE):
        mask[row(y) - half : row(y) + half + 1, 20 : W - 20] = 255
    if dashes:
        x = 0.2
        while x + DASH < W * RES - 0.2:
            if missing_dash is None or abs(x - missing_dash) > 1e-6:
                c0, c1 = int(x / RES), int((x + DASH) / RES)
                mask[row(0.0) - half : row(0.0) + half + 1, c0:c1] = 255
            x += DASH + GAP
    rows, cols = np.nonzero(mask)
    return LaneMap.build(mask, info), info.pixel_to_world(cols, rows)


def vehicle_cloud(world: np.ndarray, pose: np.ndarray, reach: tuple[float, float] = (0.3, 1.5)) -> np.ndarray:
    """The map paint a camera at `pose` sees ahead, in the vehicle frame (every other pixel)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    local = (world - pose[:2]) @ np.array([[c, -s], [s, c]])
    keep = (local[:, 0] > reach[0]) & (local[:, 0] < reach[1]) & (np.abs(local[:, 1]) < 0.6)
    return local[keep][::2]


def field(lanemap: LaneMap, estimate_mount: bool = False) -> FieldRegistration:
    cam = Camera(Intrinsics(640, 480, 400, 400, 320, 240), Mount(0.1, 0.0, 0.18, 22.0))
    return FieldRegistration(lanemap, MountModel(cam), FieldSettings(sigma=0.008, gate=LANE / 4, correlation=4.0), estimate_mount)


def prior(mean: np.ndarray, sigma_xy: float, sigma_yaw: float) -> Prior:
    return Prior(np.r_[mean, 0.0, 0.0], np.diag([sigma_xy**-2, sigma_xy**-2, sigma_yaw**-2, 1e4, 1e4]))


def test_map_classes_and_paint_measured_from_the_map() -> None:
    lanemap, _ = straight_road()
    s = lanemap.stats
    assert s.marking_width == pytest.approx(LINE, rel=0.3)
    assert s.dash_length == pytest.approx(DASH, rel=0.15)
    assert s.dash_period == pytest.approx(DASH + GAP, rel=0.05)
    centre = lanemap.classes[H // 2 - 2 : H // 2 + 3]
    assert set(np.unique(centre[centre >= 0])) == {LineClass.DASHED}
    assert set(np.unique(lanemap.classes[lanemap.classes >= 0])) == {LineClass.SOLID, LineClass.DASHED}


def test_dashes_merged_by_a_streak_are_either_class_not_a_solid_line() -> None:
    """A light streak joining two dashes makes one long blob, which its length calls solid; between the
    dashes of its run, in line with them, it is paint of either class (a dashed onboard point matches it), while
    the solid lines a lane width beside the dashes keep their class and the dashes away from it theirs."""
    lanemap, _ = straight_road()
    mask = lanemap.mask.copy()
    centre = H // 2
    # the dashes at x = 2.0-2.15 m and 2.3-2.45 m, joined across their gap by a 2 px streak
    mask[centre - 1 : centre + 1, round(2.15 / RES) : round(2.3 / RES)] = 255
    merged = LaneMap.build(mask, lanemap.info)
    run = merged.classes[centre - 2 : centre + 3, round(2.0 / RES) : round(2.45 / RES)]
    assert set(np.unique(lanemap.classes[centre - 2 : centre + 3, round(2.0 / RES) : round(2.45 / RES)])) >= {LineClass.DASHED}
    assert set(np.unique(run[run >= 0])) == {LineClass.UNKNOWN}
    far = merged.classes[centre - 2 : centre + 3, round(5.0 / RES) : round(6.5 / RES)]
    assert set(np.unique(far[far >= 0])) == {LineClass.DASHED}
    lines = np.r_[merged.classes[centre - round(LANE / RES) - 2 : centre - round(LANE / RES) + 3].ravel()]
    assert set(np.unique(lines[lines >= 0])) == {LineClass.SOLID}
    on_run = np.array([[2.37, 0.0], [2.07, 0.0]])
    for cls in (LineClass.DASHED, LineClass.SOLID):  # either class finds the run's paint
        q, _, inside = merged.nearest(on_run, cls)
        assert inside.all() and np.hypot(*(q - on_run).T).max() < 0.01
    q, _, inside = lanemap.nearest(on_run, LineClass.SOLID)  # unmerged: no solid paint there
    assert not (inside & (np.hypot(*(q - on_run).T) < 0.05)).any()


def test_white_pieces_beside_yellow_dashes_are_solid() -> None:
    """Dashes are a pattern of their colour: Duckietown's white lines, cut into a few short pieces by the map's
    glare, are not dashes because its yellow centre line is dashed."""
    mask = np.zeros((H, W), np.uint8)
    yellow = np.zeros((H, W), np.uint8)
    info = MapInfo(Path("tiles.png"), RES, (0.0, -1.0), H, W)
    centre, side = H // 2, H // 2 - round(LANE / RES)
    for c in range(20, W - 60, 60):  # yellow dashes 30 px long, 5 px wide
        mask[centre - 2 : centre + 3, c : c + 30] = yellow[centre - 2 : centre + 3, c : c + 30] = 255
    for c0, c1 in ((20, 400), (450, 480), (520, 1000), (1050, 1090), (1150, 1580)):  # a white line in pieces
        mask[side - 4 : side + 5, c0:c1] = 255
    lm = LaneMap.build(mask, info, yellow=yellow)
    white = lm.classes[side - 4 : side + 5]
    assert set(np.unique(white[white >= 0])) == {LineClass.SOLID}
    dashes = lm.classes[centre - 2 : centre + 3]
    assert set(np.unique(dashes[dashes >= 0])) == {LineClass.DASHED}


def test_dash_split_sits_above_the_dash_pattern_not_at_the_widest_gap() -> None:
    """Solid lines come in any lengths: the widest length gap lies between two of them, yet only the
    repeated dash length is dashed."""
    dashes = np.full(18, 37.0) + np.arange(18) % 3  # px, 0.15 m dashes at 5 mm
    pieces = np.array([93.0, 113.0, 130.0, 356.0, 503.0, 1774.0, 2508.0])
    split = _split_short_long(np.r_[dashes, pieces])
    assert split is not None and dashes.max() < split < pieces.min()
    assert _split_short_long(pieces) is None  # no repeated length: no dashes


def test_solid_lines_cut_everywhere_by_light_streaks_stay_solid() -> None:
    """Where the map shows nothing (glare, a light streak), a solid line breaks into pieces of any length.
    With every solid line cut, the pieces' lengths (their lines are longer still) show where the dashes end:
    each piece is solid, however short, and the dashes stay dashed."""
    lanemap, _ = straight_road()
    mask, unknown = lanemap.mask.copy(), np.zeros((H, W), bool)
    for y, pieces in ((-LANE, (0.35, 0.5, 0.7, 2.5)), (LANE, (3.9,))):  # m; a dash is 0.15 m
        rows = slice(H // 2 + round(y / RES) - 10, H // 2 + round(y / RES) + 10)
        start = 20
        for piece in pieces:
            streak = slice(start + round(piece / RES), start + round(piece / RES) + 8)
            mask[rows, streak], unknown[rows, streak] = 0, True
            start = streak.stop
    classes = LaneMap.build(mask, lanemap.info, unknown=unknown).classes
    lines = np.r_[
        classes[H // 2 - round(LANE / RES) - 3 : H // 2 - round(LANE / RES) + 4].ravel(),
        classes[H // 2 + round(LANE / RES) - 3 : H // 2 + round(LANE / RES) + 4].ravel(),
    ]
    assert set(np.unique(lines[lines >= 0])) == {LineClass.SOLID}
    centre = classes[H // 2 - 2 : H // 2 + 3]
    assert set(np.unique(centre[centre >= 0])) == {LineClass.DASHED}


def test_map_cleaning_drops_blobs_that_are_not_lines() -> None:
    lanemap, _ = straight_road()
    mask = lanemap.mask.copy()
    cv2.rectangle(mask, (600, 40), (700, 90), 255, -1)  # a 0.5 m x 0.25 m white box
    cv2.circle(mask, (900, 60), 3, 255, -1)  # speckle
    cleaned = LaneMap.build(mask, lanemap.info)
    assert cleaned.stats.n_dropped == 2 and cleaned.mask[40:91, 600:701].max() == 0 and cleaned.mask[60, 900] == 0
    assert cleaned.stats.pixels_kept == lanemap.stats.pixels_kept


def test_onboard_classes_against_generator_truth(synthetic_recording: Path) -> None:
    """Onboard solid / dashed labels agree with the map's true labels at the true pose (unknown excluded)."""
    cfg = compose(["dataset=folder", f"dataset.path={synthetic_recording}", "localizer=robust"])
    pipe = build_pipeline(cfg)
    loc = pipe.robust()
    labels = cv2.imread(str(synthetic_recording / "truth" / "map_labels.png"), cv2.IMREAD_UNCHANGED)  # 1 solid, 2 dashed
    info = pipe.recording.map_info
    right = total = 0
    for i in range(0, 40, 4):
        gt = pipe.truth(i)
        pts, cls, _ = loc.measurement(pipe.extractor.extract(pipe.recording.image(i)), gt)
        uv = np.rint(info.world_to_pixel(transform_points(gt, pts))).astype(int)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < info.width) & (uv[:, 1] >= 0) & (uv[:, 1] < info.height)
        truth = np.zeros(len(pts), int)
        truth[ok] = cv2.dilate(labels, np.ones((5, 5), np.uint8))[uv[ok, 1], uv[ok, 0]]
        known = (cls != LineClass.UNKNOWN) & (truth > 0)
        right += int(((cls[known] == LineClass.SOLID) == (truth[known] == 1)).sum())
        total += int(known.sum())
    assert total > 500 and right / total > 0.97, (right, total)


def test_covariance_on_a_straight_of_solid_lines_is_long_not_wide() -> None:
    lanemap, paint = straight_road(dashes=False)
    truth = np.array([3.0, 0.15, 0.0])
    src = vehicle_cloud(paint, truth)
    fit = field(lanemap).fit(src, np.full(len(src), LineClass.UNKNOWN), np.r_[truth, 0, 0], prior(truth, 0.05, 0.1))
    cov = fit.covariance[:2, :2]
    assert np.sqrt(cov[0, 0]) > 0.9 * 0.05  # along the lines: the prior alone
    assert np.sqrt(cov[1, 1]) < 0.1 * np.sqrt(cov[0, 0])  # across: pinned by the markings
    assert fit.information[0, 0] < 1e-6 * fit.information[1, 1]


def test_fusion_takes_the_prior_along_solid_lines_and_the_markings_across() -> None:
    lanemap, paint = straight_road(dashes=False)
    truth = np.array([3.0, 0.15, 0.0])
    src = vehicle_cloud(paint, truth)
    mean = compose_pose(truth, np.array([0.03, 0.02, 0.0]))  # the prediction: 3 cm ahead, 2 cm left
    fit = field(lanemap).fit(src, np.full(len(src), LineClass.UNKNOWN), np.r_[mean, 0, 0], prior(mean, 0.05, 0.1))
    err = relative(truth, fit.pose)
    assert err[0] == pytest.approx(0.03, abs=1e-3)  # longitudinal: the prior's value
    assert abs(err[1]) < 2e-3  # lateral: the markings'


def test_posterior_rejects_a_dash_period_slip_that_the_best_fit_prefers() -> None:
    """The map misses one dash; the onboard view of it fits only one period back, so the best fit alone
    slips, while the posterior keeps the motion prior's answer."""
    truth = np.array([3.0, 0.15, 0.0])
    _, paint = straight_road()
    src = vehicle_cloud(paint, truth)
    holey, _ = straight_road(missing_dash=0.2 + 12 * (DASH + GAP))  # a dash the camera sees at about 1.2 m
    cls = np.full(len(src), LineClass.UNKNOWN)
    reg = field(holey)
    starts = [compose_pose(truth, np.array([k * (DASH + GAP), 0.0, 0.0])) for k in (0, -1, 1)]
    alone = [reg.fit(src, cls, np.r_[p, 0, 0], prior(truth, 1.0, 0.5)) for p in starts]  # registration, no motion prior
    best_fit = min(alone, key=lambda f: (-f.inlier_fraction, f.rms))
    fused = [reg.fit(src, cls, np.r_[p, 0, 0], prior(truth, 0.05, 0.02)) for p in starts]  # odometry: 5 cm
    best_posterior = min(fused, key=lambda f: f.cost)
    assert abs(relative(truth, best_fit.pose)[0]) > 0.25  # plain best fit: a period off
    assert abs(relative(truth, best_posterior.pose)[0]) < 0.01


def single_arc() -> tuple[LaneMap, np.ndarray, np.ndarray]:
    """One solid circular line of radius 0.8 m centred on (1.5, 1.5), its paint cloud and the arc's centre."""
    info = MapInfo(Path("arc.png"), RES, (0.0, 0.0), 600, 600)
    centre = np.array([1.5, 1.5])
    mask = np.zeros((600, 600), np.uint8)
    cu, cv = info.world_to_pixel(centre[None])[0]
    cv2.circle(mask, (round(cu), round(cv)), round(0.8 / RES), 255, round(LINE / RES), lineType=cv2.LINE_AA)
    rows, cols = np.nonzero(mask > 127)
    return LaneMap.build((mask > 127).astype(np.uint8) * 255, info), info.pixel_to_world(cols, rows), centre


def test_a_single_arc_leaves_the_slide_along_it_to_the_prior() -> None:
    """Along one arc, the pose can rotate about the arc's centre without moving a point off the line: the
    real cost says so (weakest), and the remapped fit takes that slide from the prior and the rest from the
    markings."""
    lanemap, paint, centre = single_arc()
    truth = np.array([centre[0] + 0.5, centre[1], np.pi / 2])  # driving anticlockwise 0.3 m inside the line
    src = vehicle_cloud(paint, truth, reach=(0.3, 0.9))
    src = src[src[:, 1] < 0.0]  # the camera sees only the line on its right: the outer arc
    cls = np.full(len(src), LineClass.UNKNOWN)
    reg = field(lanemap)
    lever = float(np.sqrt(np.mean(np.sum(src**2, axis=1))))
    slide = 0.04  # radians about the centre: 2 cm along the path
    c, s = np.cos(slide), np.sin(slide)
    slid = np.r_[centre + np.array([[c, -s], [s, c]]) @ (truth[:2] - centre), truth[2] + slide]
    mean = slid + np.array([0.01, 0.0, 0.0])  # the prediction: slid along the arc, and 1 cm off it
    fit = reg.fit(src, cls, np.r_[mean, 0, 0], prior(mean, 0.05, 0.1))
    std, direction = reg.weakest(src, cls, fit, lever)
    assert std > lanemap.stats.marking_width  # the slide is not constrained
    assert abs(direction[2]) * 0.5 == pytest.approx(np.hypot(*direction[:2]), rel=0.1)  # a rotation about the centre
    remapped = reg.fit(src, cls, np.r_[mean, 0, 0], prior(mean, 0.05, 0.1), degenerate=direction)
    metric = np.diag([1.0, 1.0, lever**2])  # yaw as the displacement it causes at the points

    def along(pose: np.ndarray) -> float:
        d = pose - mean  # world frame, as the state (small: no wrap)
        return float(direction[:3] @ metric @ d / np.sqrt(direction[:3] @ metric @ direction[:3]))

    assert abs(along(fit.pose)) > 2e-3  # the flat cost's small biases (the drawn ring's pixels) pulled the plain fit along
    assert abs(along(remapped.pose)) < 0.1 * abs(along(fit.pose))  # the remapped fit keeps the prior's slide
    radius = np.hypot(*(remapped.pose[:2] - centre))
    assert radius == pytest.approx(np.hypot(*(fit.pose[:2] - centre)), abs=1e-3)  # across the arc: the markings'
    assert abs(radius - 0.5) < 5e-3  # not the prediction's 1 cm


def test_motion_covariance_grows_with_distance_and_turn() -> None:
    noise = MotionNoise()
    cov = np.zeros((3, 3))
    pose = np.zeros(3)
    sizes = []
    for _ in range(5):
        step = np.array([0.1, 0.0, 0.05])
        pose, cov = propagate(pose, cov, step, step_covariance(step, 0.1, noise))
        sizes.append(np.trace(cov))
    assert np.all(np.diff(sizes) > 0)
    short = step_covariance(np.array([0.01, 0.0, 0.0]), 0.1, noise)
    long = step_covariance(np.array([0.1, 0.0, 0.3]), 0.1, noise)
    assert long[0, 0] > short[0, 0] and long[2, 2] > short[2, 2]


def test_constant_velocity_filters_the_twist_and_ignores_what_the_markings_did_not_measure() -> None:
    """On a steady arc the filtered twist converges to the true one from noisy estimates; a frame whose
    estimate is only the prediction (no information) leaves the twist as it was."""
    noise = MotionNoise(trans_per_m=0.1, rot_per_rad=0.1, rot_per_m=0.05, trans_per_s=0.1, rot_per_s=0.5)
    model = MotionModel(Motion.CONSTANT_VELOCITY, MotionNoise(), noise)
    rng = np.random.default_rng(0)
    twist, dt, sd = np.array([0.5, 0.0, 0.8]), 1 / 30, 0.002
    truth = np.zeros(3)
    pose, cov = truth.copy(), np.eye(3) * sd**2
    model.observe(0.0, pose, cov)
    for k in range(1, 60):
        truth = compose_pose(truth, twist * dt)
        model.predict(pose, cov, k * dt, None)
        pose = truth + rng.normal(0, sd, 3) * [1, 1, 0.1]  # a measurement, cm-accurate in position
        cov = np.diag([sd**2, sd**2, (0.1 * sd) ** 2])
        model.observe(k * dt, pose, cov)
    differencing = np.sqrt(2) * sd / dt  # the speed error of the difference of two estimates
    assert abs(model.velocity[0] - twist[0]) < 0.5 * differencing and abs(model.velocity[2] - twist[2]) < 0.05
    before = model.velocity
    predicted, cov_pred = model.predict(pose, cov, 60 * dt, None)
    model.observe(60 * dt, predicted, cov_pred)  # no measurement: the prediction stands
    assert np.allclose(model.velocity, before)


def _drive_with_biased_odometry(model: MotionModel, frames: int, measured_heading: bool) -> np.ndarray:
    """Drive a circle at 0.5 m/s, 0.3 rad/s with odometry that reads 3 % long and carries a 0.01 rad/s
    yaw-rate bias; every frame the estimate is the truth with a cm-level position error and, when
    `measured_heading`, a heading known to 0.1 deg (else the prediction's heading, as along one arc).
    Returns the last true pose."""
    rng = np.random.default_rng(1)
    dt, twist = 0.1, np.array([0.5, 0.0, 0.3])
    truth = np.zeros(3)
    pose, cov = truth.copy(), np.diag([1e-4, 1e-4, 1e-6])
    model.observe(0.0, pose, cov)
    for k in range(1, frames + 1):
        step = twist * dt
        odometry = np.array([step[0] * 1.03, step[1] * 1.03, step[2] + 0.01 * dt])
        truth = compose_pose(truth, step)
        predicted, cov_pred = model.predict(pose, cov, k * dt, odometry)
        sd = 0.005
        pose = truth + rng.normal(0, sd, 3) * [1, 1, 0]
        pose[2] = truth[2] + rng.normal(0, np.radians(0.1)) if measured_heading else predicted[2]
        cov = np.diag([sd**2, sd**2, np.radians(0.1) ** 2 if measured_heading else cov_pred[2, 2]])
        model.observe(k * dt, pose, cov)
    return truth


def test_odometry_calibration_is_learnt_from_the_fixes() -> None:
    """Biased odometry (3 % long, 0.01 rad/s yaw-rate bias) with fixes of position and heading: the model
    learns both, and its next prediction is closer to the truth than the raw odometry's."""
    noise = MotionNoise(yaw_bias=0.02, scale=0.05)
    model = MotionModel(Motion.ODOMETRY, noise, MotionNoise())
    truth = _drive_with_biased_odometry(model, 100, measured_heading=True)
    bias, scale = model.calibration
    assert bias == pytest.approx(0.01, abs=0.002)
    assert scale == pytest.approx(0.03, abs=0.005)
    # one more second without fixes, each frame keeping its prediction (as the tracker does on a lost frame)
    plain = MotionModel(Motion.ODOMETRY, MotionNoise(), MotionNoise())
    plain.observe(10.0, truth, np.eye(3) * 1e-6)
    learnt_pose, plain_pose, t = truth.copy(), truth.copy(), 10.0
    for _ in range(10):
        t += 0.1
        odometry = np.array([0.05 * 1.03, 0.0, 0.03 + 0.001])
        truth = compose_pose(truth, np.array([0.05, 0.0, 0.03]))
        for m, p in ((model, learnt_pose), (plain, plain_pose)):
            predicted, cov_pred = m.predict(p, np.eye(3) * 1e-6, t, odometry)
            m.observe(t, predicted, cov_pred)
            p[:] = predicted
    assert abs(learnt_pose[2] - truth[2]) < 0.2 * abs(plain_pose[2] - truth[2])
    assert np.hypot(*(learnt_pose[:2] - truth[:2])) < 0.3 * np.hypot(*(plain_pose[:2] - truth[:2]))


def test_odometry_calibration_off_is_plain_odometry_and_a_free_heading_teaches_no_bias() -> None:
    """With zero prior spreads the prediction is the odometry composed, to the bit; with estimates whose
    heading is only the prediction's (an arc that leaves it free), no yaw-rate bias is learnt from them."""
    off = MotionModel(Motion.ODOMETRY, MotionNoise(), MotionNoise())
    pose, cov, step = np.array([0.3, -0.2, 0.4]), np.diag([1e-4, 2e-4, 1e-5]), np.array([0.05, 0.001, 0.02])
    off.observe(0.0, pose, cov)
    expected = propagate(pose, cov, step, step_covariance(step, 0.1, MotionNoise()))
    got = off.predict(pose, cov, 0.1, step)
    assert np.array_equal(got[0], expected[0]) and np.array_equal(got[1], expected[1])
    model = MotionModel(Motion.ODOMETRY, MotionNoise(yaw_bias=0.02, scale=0.05), MotionNoise())
    _drive_with_biased_odometry(model, 100, measured_heading=False)
    assert abs(model.calibration[0]) < 0.002  # the heading was never measured: the bias stays at its prior


def test_a_line_cut_by_an_unknown_region_does_not_pull_points_to_its_end() -> None:
    """Beyond a dash's real end a point is pulled to the end; beyond an end made by an unknown region
    (glare, a light streak) it is matched to the line only."""
    lanemap, _ = straight_road(dashes=False)
    info = lanemap.info
    cut = lanemap.mask.copy()
    cut[:, 800:900] = 0  # both solid lines end at x = 4 m and resume at 4.5 m
    unknown = np.zeros(cut.shape, bool)
    unknown[:, 805:895] = True
    beyond = np.array([[4.06, LANE + 0.004], [4.06, -LANE - 0.004]])  # 6 cm past the ends, 4 mm off the lines
    for region, pulled in ((None, True), (unknown, False)):
        q, normal, _ = LaneMap.build(cut, info, unknown=region).nearest(beyond, LineClass.SOLID)
        along = np.abs(beyond[:, 0] - q[:, 0])
        assert np.all(along > 0.05) if pulled else np.all(along < 1e-9), (region is None, along)
        assert np.allclose(np.abs(normal[:, 1]), 1.0, atol=0.05)  # the normal of the line, not of its end cap
    assert LaneMap.build(cut, info, unknown=unknown).unknown.covers(np.array([[4.25, LANE]])).all()


def test_a_light_streak_across_a_line_is_an_unknown_region_not_a_gap() -> None:
    """A bright band wider than a line merges with the line where they cross: the aerial extractor drops
    the crossing and reports it as a region where the map cannot show a marking."""
    bgr = np.full((200, 400, 3), 110, np.uint8)
    bgr[95:100, :] = 230  # a 2.5 cm tape line along the map
    band = np.zeros((200, 400), np.uint8)
    cv2.line(band, (150, 0), (230, 199), 255, 16)  # an 8 cm light streak across it (a line is at most 6 cm)
    bgr[band > 0] = np.maximum(bgr[band > 0], 175)
    info = MapInfo(Path("streak.png"), RES, (0.0, 0.0), 200, 400)
    aerial = extract_aerial(bgr, info, AerialSettings())
    crossing = (slice(95, 100), slice(185, 200))
    assert aerial.mask[crossing].max() == 0 and aerial.unseen[crossing].all()
    assert aerial.mask[95:100, 20:100].min() == 255 and not aerial.unseen[95:100, 20:100].any()


def test_pitch_offset_recovered_from_frames(synthetic_recording: Path) -> None:
    """The generator's true per-frame pitch wobble is recovered from the image to within 0.1 deg."""
    cfg = compose(["dataset=folder", f"dataset.path={synthetic_recording}", "localizer=robust"])
    pipe = build_pipeline(cfg)
    loc = pipe.robust()
    wobble = pd.read_csv(synthetic_recording / "truth" / "mount_wobble.csv")
    errors = []
    for i in range(0, 40, 3):
        gt = pipe.truth(i)
        pts, cls, _ = loc.measurement(pipe.extractor.extract(pipe.recording.image(i)), gt)
        prior = loc.registration_prior(gt)
        fit = loc.field.fit(pts, cls, prior.mean, prior)
        errors.append(abs(np.degrees(fit.mount[0]) - wobble.pitch_offset_deg[i]))
    assert np.median(errors) < 0.1, errors
    assert max(abs(wobble.pitch_offset_deg[:40])) > 0.2  # the frames really pitch


def test_robust_tracks_a_short_recording_the_paper_does_not(synthetic_recording: Path, tmp_path: Path) -> None:
    strict = ["metrics.success.position_m=0.05", "metrics.success.heading_deg=2", "logging.rerun=false", "logging.progress=false"]
    common = ["dataset=folder", f"dataset.path={synthetic_recording}", *strict]
    robust = run(compose([*common, "localizer=robust"]), tmp_path / "robust").summary
    paper = run(compose([*common, "localizer=paper"]), tmp_path / "paper").summary
    assert robust["success_rate"] >= 0.95, robust["success_rate"]
    assert paper["success_rate"] < robust["success_rate"] - 0.1, (paper["success_rate"], robust["success_rate"])
    assert robust["lane_flips"] == 0 and robust["false_confidence_rate"] == 0.0
    table = pd.read_csv(tmp_path / "robust" / "per_frame.csv")
    assert table[["x", "y", "yaw", "cov_xx", "cov_yy", "cov_yawyaw"]].notna().all().all()
    assert set(table.status) <= {"ok", "degenerate", "lost"} and (table.status == "ok").mean() > 0.9
    assert {"pitch_error_deg_median", "nees_mean"} <= set(robust)
    # the odometry's learnt calibration is reported from the first odometry prediction on (frame 0 has none)
    assert table.odom_yaw_bias.iloc[0] != table.odom_yaw_bias.iloc[0]
    assert table[["odom_yaw_bias", "odom_scale"]].iloc[1:].notna().all().all()
    assert abs(table.odom_scale.iloc[-1]) < 0.05 and abs(table.odom_yaw_bias.iloc[-1]) < 0.01  # within the priors


def test_paper_localizer_with_the_mount_estimated(synthetic_recording: Path, tmp_path: Path) -> None:
    """extractor.mount=estimated re-projects the paper's frames with their own pitch: the per-frame pitch follows
    the generator's wobble, and tracking is no worse than with camera.yaml's mount."""
    common = ["dataset=folder", f"dataset.path={synthetic_recording}", "logging.rerun=false", "logging.progress=false"]
    estimated = run(compose([*common, "extractor.mount=estimated"]), tmp_path / "estimated").summary
    fixed = run(compose(common), tmp_path / "fixed").summary
    table = pd.read_csv(tmp_path / "estimated" / "per_frame.csv")
    assert table.pitch_offset_deg.notna().all() and table.pitch_offset_deg.abs().max() > 0.1
    assert estimated["pitch_error_deg_median"] < 0.2
    assert estimated["success_rate"] >= fixed["success_rate"] - 0.02, (estimated["success_rate"], fixed["success_rate"])
    with pytest.raises(ConfigError, match=r"extractor\.mount"):
        build_pipeline(compose([*common, "extractor.mount=sometimes"]))


def _bev_of(ground: np.ndarray, pose: np.ndarray, spec: BevSpec, cell: float) -> np.ndarray:
    """The BEV (BGR) a vehicle at `pose` sees of a ground texture (`cell` metres per pixel, origin at its centre)."""
    rows, cols = np.indices(spec.shape)
    world = transform_points(pose, spec.pixel_to_vehicle(cols.ravel(), rows.ravel()))
    gx = (world[:, 0] / cell + ground.shape[1] / 2).reshape(spec.shape).astype(np.float32)
    gy = (world[:, 1] / cell + ground.shape[0] / 2).reshape(spec.shape).astype(np.float32)
    grey = cv2.remap(ground, gx, gy, cv2.INTER_LINEAR)
    return cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)


def test_recent_keeps_the_newest_size_results_and_forgets_the_oldest() -> None:
    """`Recent` answers for every kept key, up to `size` of them, forgets the oldest first, and matches by the
    caller's test (an array by identity, not by its contents)."""
    recent: Recent[int, str] = Recent(5)
    for k in range(4):
        recent.keep(k, str(k))
    assert [recent.find(lambda key, k=k: key == k) for k in range(4)] == ["0", "1", "2", "3"]  # partly filled: all kept
    for k in range(4, 7):
        recent.keep(k, str(k))
    assert [recent.find(lambda key, k=k: key == k) for k in range(7)] == [None, None, "2", "3", "4", "5", "6"]
    a = np.zeros(3)
    arrays: Recent[np.ndarray, int] = Recent(2)
    arrays.keep(a, 1)
    assert arrays.find(lambda key: key is a) == 1 and arrays.find(lambda key: key is a.copy()) is None


def test_remembered_map_answers_and_homographies_are_the_ones_computed_afresh() -> None:
    """The registration remembers its last residual evaluations and the mount model its last homographies (a
    fit's final state is evaluated several times over): what they return equals a fresh computation, a state
    or an offset not seen before is computed, and a copy of the points is looked up anew."""
    lanemap, world = straight_road()
    reg = field(lanemap, estimate_mount=True)
    pose = np.array([1.0, 0.0, 0.02])
    pts = vehicle_cloud(world, pose)
    cls = np.full(len(pts), LineClass.UNKNOWN, np.int8)
    state = np.r_[pose, 0.01, -0.005]
    first = reg.residuals(pts, cls, state)
    again = reg.residuals(pts, cls, state.copy())
    fresh = field(lanemap, estimate_mount=True).residuals(pts.copy(), cls, state)
    for a, b, c in zip(first, again, fresh, strict=True):
        assert np.array_equal(a, b) and np.array_equal(a, c)
    moved = reg.residuals(pts, cls, state + np.r_[0.01, 0.0, 0.0, 0.0, 0.0])
    assert not np.array_equal(moved[0], first[0])
    model = reg.mount
    offsets = [np.array([0.001 * k, -0.002 * k]) for k in range(20)]  # more than it keeps
    for o in offsets + offsets[:3]:
        assert np.array_equal(model.apply(pts, o), MountModel(model.camera).apply(pts, o))


def test_the_floor_texture_measures_a_turn_the_lines_cannot() -> None:
    """BevMotion with a search radius finds the heading change of a step from the texture alone (to within its
    full-resolution candidate spacing, the yaw sigma of its step covariance), and the translation with it;
    without the search a 3 degree turn is taken as none."""
    spec = BevSpec()
    rng = np.random.default_rng(0)
    cell = 0.0025
    ground = cv2.GaussianBlur(rng.uniform(0, 255, (1600, 1600)).astype(np.float32), (0, 0), 1.5).astype(np.uint8)
    motion = BevMotion(spec, np.ones(spec.shape, bool))
    start = np.array([-0.8, 0.1, 0.3])
    step = np.array([0.02, 0.004, np.radians(3.0)])
    before, after = _bev_of(ground, start, spec, cell), _bev_of(ground, compose_pose(start, step), spec, cell)
    found, peak = motion.step(before, after, 0.0, np.radians(10.0))
    spacing = motion.heading_spacing
    assert abs(found[2] - step[2]) < spacing and np.hypot(*(found[:2] - step[:2])) < spec.resolution
    plain, plain_peak = motion.step(before, after, 0.0)
    assert plain[2] == 0.0 and plain_peak < peak


def test_the_texture_step_covariance_turns_about_the_view_ahead() -> None:
    """A narrow view ahead tells a turn from a sideways shift poorly: the step covariance correlates dy with dyaw
    negatively (a turn about the view's centre, ahead of the vehicle), and its heading sigma is the search's spacing."""
    spec = BevSpec()
    motion = BevMotion(spec, np.ones(spec.shape, bool))
    cov = motion.step_covariance
    centre_x = 0.5 * (spec.x_min + spec.x_max)
    assert cov[1, 2] == pytest.approx(-centre_x * cov[2, 2], rel=0.05)
    assert np.sqrt(cov[2, 2]) == pytest.approx(motion.heading_spacing)


def test_a_texture_step_gives_constant_velocity_its_twist_before_any_estimate() -> None:
    """Before any estimate has corrected the twist, the floor's measured step sets it (a start in a bend knows
    its turn rate at once); once an estimate has, the texture is asked again only after a degenerate frame."""
    noise = MotionNoise(trans_per_m=0.1, rot_per_rad=0.1, rot_per_m=0.05, trans_per_s=0.1, rot_per_s=2.0, start_speed=1.0)
    model = MotionModel(Motion.CONSTANT_VELOCITY, MotionNoise(), noise)
    dt, step = 1 / 30, np.array([0.0167, 0.0, np.radians(0.84)])
    model.observe(0.0, np.zeros(3), np.eye(3) * 1e-6)
    predicted, _ = model.predict(np.zeros(3), np.eye(3) * 1e-6, dt, None, TextureStep(step, np.eye(3) * 1e-10, dt))
    assert np.allclose(predicted, compose_pose(np.zeros(3), step), atol=1e-6)
    assert np.allclose(model.velocity, step / dt, rtol=1e-3)
    model.observe(dt, predicted, np.eye(3) * 1e-6)
    assert model.knows_velocity
    spec = BevSpec()
    bev = np.zeros((*spec.shape, 3), np.uint8)
    frame = FrameInput(2, 2 * dt, SimpleNamespace(bev=bev), None)
    motion = BevMotion(spec, np.ones(spec.shape, bool))
    assert model.texture_step(motion, [(dt, bev)], frame) is None
    assert model.texture_step(motion, [(dt, bev)], frame, degenerate=True) is not None


def test_the_texture_step_spans_a_few_of_the_textures_scale_and_refuses_an_impossible_one() -> None:
    """At a known speed the step is measured from the oldest view the floor has moved at most two texture scales
    since (`BevMotion.baseline`: 4 cm here, two frames at 0.5 m/s and 30 fps), and found to within a BEV pixel;
    a step the twist's covariance calls impossible (a correlation locked on the wrong peak) leaves the twist as it is."""
    spec = BevSpec()
    rng = np.random.default_rng(1)
    cell = 0.0025
    ground = cv2.GaussianBlur(rng.uniform(0, 255, (1600, 1600)).astype(np.float32), (0, 0), 1.5).astype(np.uint8)
    motion = BevMotion(spec, np.ones(spec.shape, bool))
    assert motion.baseline(0.5, 0.0) == pytest.approx(2 * motion.texture_px * spec.resolution / 0.5)
    noise = MotionNoise(trans_per_m=0.1, rot_per_rad=0.1, rot_per_m=0.05, trans_per_s=0.1, rot_per_s=2.0, start_speed=1.0)
    model = MotionModel(Motion.CONSTANT_VELOCITY, MotionNoise(), noise)
    dt, speed = 1 / 30, 0.5
    poses = [np.array([-0.8 + speed * dt * k, 0.1, 0.0]) for k in range(6)]
    for k in range(5):  # a twist corrected by estimates on the truth
        model.predict(poses[k - 1] if k else poses[0], np.eye(3) * 1e-6, k * dt, None)
        model.observe(k * dt, poses[k], np.eye(3) * 1e-6)
    views = [(k * dt, _bev_of(ground, poses[k], spec, cell)) for k in range(5)]
    frame = FrameInput(5, 5 * dt, SimpleNamespace(bev=_bev_of(ground, poses[5], spec, cell)), None)
    texture = model.texture_step(motion, views, frame, degenerate=True)
    assert texture is not None and texture.interval == pytest.approx(2 * dt)
    assert np.hypot(*(texture.step[:2] - relative(poses[3], poses[5])[:2])) < spec.resolution
    before = model.velocity
    wrong = TextureStep(np.array([0.2, 0.0, 0.0]), texture.covariance, texture.interval)  # 3 m/s
    model.predict(poses[4], np.eye(3) * 1e-6, 5 * dt, None, wrong)
    assert np.array_equal(model.velocity, before)


def test_paint_band_hardly_rewards_a_narrower_band() -> None:
    """The width-as-noise residual scores a cloud whose paint band looks narrower (a wrong pitch scales the far
    ground) far better than the true one; with the paint band (localizer.paint_band) a point's offset within a
    quarter marking width is no misfit, so narrowing gains a small fraction of that, while a shift by one marking
    width still costs."""
    lanemap, world = straight_road(dashes=False)
    pose = np.array([2.0, 0.0, 0.0])
    solid = np.full(len(world), LineClass.SOLID, np.int8)
    pts, cls = grid_downsample(vehicle_cloud(world, pose), solid, point_cell(lanemap))
    line = np.where(pts[:, 1] > 0, LANE, -LANE)
    narrowed = np.column_stack([pts[:, 0], line + 0.6 * (pts[:, 1] - line)])
    shifted = pts + np.array([0.0, lanemap.stats.marking_width])
    cam = Camera(Intrinsics(640, 480, 400, 400, 320, 240), Mount(0.1, 0.0, 0.18, 22.0))
    state = np.r_[pose, 0.0, 0.0]
    gain, shift_cost = {}, {}
    for band in (False, True):
        reg = FieldRegistration(lanemap, MountModel(cam), map_settings(lanemap, RES, LANE, paint_band=band), False)
        truth, narrow, shift = (reg.cost(*reg.residuals(p, cls, state, jacobian=False)[:2]) for p in (pts, narrowed, shifted))
        gain[band], shift_cost[band] = truth - narrow, shift - truth
    assert gain[False] > 10.0  # the bias: a band 0.6 as wide fits "better" by that much
    assert 0 <= gain[True] < 0.25 * gain[False]
    assert shift_cost[True] > 10.0
    # the paint's width lies across the line: a point beyond a dash's end keeps its full pull along it
    dashed, _ = straight_road()
    past_end = np.array([[0.2 + DASH + 0.02, 0.0]])  # 2 cm beyond the first dash's end, on its line
    ends = []
    for band in (False, True):
        reg = FieldRegistration(dashed, MountModel(cam), map_settings(dashed, RES, LANE, paint_band=band), False)
        ends.append(reg.residuals(past_end, np.array([LineClass.DASHED], np.int8), np.zeros(5), jacobian=False)[0][0])
    band = point_cell(dashed) / 2  # what the band takes off a point beside the line
    assert abs(ends[0]) > 0.015 and 0 <= abs(ends[0]) - abs(ends[1]) < 0.2 * band
