"""Tests of the synthetic world generator: layouts, marking truth, onboard geometry, recordings, determinism, cache."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from lanebench.camera import Camera
from lanebench.errors import ConfigError
from lanebench.geometry import relative, transform_points
from lanebench.recording import MapInfo, load_recording, read_image
from lanebench.world import generate as gen
from lanebench.world.aerial import AerialStyle, render_aerial
from lanebench.world.camera_render import (
    RENDERERS,
    cast_rays,
    render_frame,
    render_marking_labels,
    render_marking_mask,
    render_scene,
    sure_surfaces,
)
from lanebench.world.drive import DriveSpec, drive, lane_centre
from lanebench.world.generate import SyntheticConfig, cached_recording, generate_recording, recording_key
from lanebench.world.markings import MarkingKind, RoadSpec, dash_intervals, road_markings
from lanebench.world.noise import rng_for
from lanebench.world.plane_warp import pixel_from_world
from lanebench.world.scene import World, WorldSpec, build_world
from lanebench.world.schedules import wobbled_mount
from lanebench.world.track import TRACK_NAMES, make_track

# cheap but complete recordings: coarse floor texture, small room, a few frames
FAST = {"n_frames": 3, "ground_resolution": 0.005, "room_margin": 0.8}


@pytest.fixture(scope="module")
def world() -> World:
    return build_world(WorldSpec())


@pytest.fixture(scope="module")
def camera() -> Camera:
    return SyntheticConfig().camera()


def _map_info(aerial) -> MapInfo:
    g = aerial.grid
    return MapInfo(Path("map.png"), g.resolution, g.origin, g.height, g.width)


def _pixel(info: MapInfo, xy: np.ndarray) -> tuple[int, int]:
    u, v = np.round(info.world_to_pixel(np.atleast_2d(xy))[0]).astype(int)
    return int(v), int(u)


# ---------------------------------------------------------------- layouts and markings


@pytest.mark.parametrize("name", [n for n in TRACK_NAMES if not n.startswith("tiles")])  # tile loops: Duckietown-sized
def test_layout_is_a_closed_counter_clockwise_loop_sized_for_a_room(name: str) -> None:
    c = make_track(name)
    assert np.allclose(np.diff(c.s), c.spacing)
    assert np.linalg.norm(c.xy[0] - c.xy[-1]) == pytest.approx(c.spacing, rel=0.05)  # the loop closes
    assert c.turns == 1
    x0, x1, y0, y1 = c.bounds(RoadSpec().half_width)
    assert 4.0 < x1 - x0 < 8.0 and 2.0 < y1 - y0 < 6.0
    assert 1.0 / np.abs(c.curvature).max() > RoadSpec().lane_width + 0.3  # every line stays drivable
    assert c.xy[0, 0] == pytest.approx(0.0, abs=1e-9) and c.heading[0] == pytest.approx(0.0, abs=1e-6)


def test_kidney_has_a_concave_side_while_oval_and_rectangle_are_convex() -> None:
    k = make_track("kidney").curvature
    assert k.min() < -0.3 and k.max() > 0.3
    for name in ("oval", "rectangle"):
        assert make_track(name).curvature.min() > -1e-6
    oval = make_track("oval")
    assert np.max(oval.curvature) == pytest.approx(1 / 1.1, rel=0.02)  # the half circles have radius 1.1 m


def test_dash_pattern_and_worn_paint() -> None:
    track, road = make_track("oval"), RoadSpec()
    marks = road_markings(track, road)
    solids = [m for m in marks if m.kind == MarkingKind.SOLID]
    dashes = [m for m in marks if m.kind == MarkingKind.DASHED]
    assert len(solids) == 2 and len(dashes) == len(dash_intervals(track.length, 0.15, 0.15))
    lengths = [np.sum(np.linalg.norm(np.diff(d.centre, axis=0), axis=1)) for d in dashes]
    assert np.allclose(lengths, road.dash_length, atol=1e-3)
    worn = replace(road, dash_drop=0.5)
    kept = [m.name for m in road_markings(track, worn, rng_for(1, "d")) if m.kind == MarkingKind.DASHED]
    assert 0.25 * len(dashes) < len(kept) < 0.75 * len(dashes)
    assert kept == [m.name for m in road_markings(track, worn, rng_for(1, "d")) if m.kind == MarkingKind.DASHED]


# ---------------------------------------------------------------- aerial map truth


def test_aerial_truth_mask_is_where_the_geometry_says(world: World) -> None:
    aerial = render_aerial(world, AerialStyle(), rng_for(0, "aerial"))
    info = _map_info(aerial)
    assert aerial.image.shape == (*aerial.markings.shape, 3) and aerial.image.dtype == np.uint8
    track, lw = world.track, world.road.lane_width
    for s in np.linspace(0, track.length, 13)[:-1]:
        xy, h = track.at(s)
        n = np.array([-np.sin(h[0]), np.cos(h[0])])
        for offset in (lw, -lw):  # both solid lines
            r, c = _pixel(info, xy[0] + offset * n)
            assert aerial.markings[r, c] == 255 and aerial.labels[r, c] == MarkingKind.SOLID
        for offset in (lw / 2, -lw / 2, 1.6 * lw):  # lane centres and outside the road
            r, c = _pixel(info, xy[0] + offset * n)
            assert aerial.markings[r, c] == 0
    for s0, s1 in dash_intervals(track.length, 0.15, 0.15)[:10]:
        r, c = _pixel(info, track.at(0.5 * (s0 + s1))[0][0])
        assert aerial.labels[r, c] == MarkingKind.DASHED
        r, c = _pixel(info, track.at(s1 + 0.075)[0][0])  # middle of the gap
        assert aerial.markings[r, c] == 0
    painted = 2 * track.length * 0.025 + len(dash_intervals(track.length, 0.15, 0.15)) * 0.15 * 0.025
    assert np.count_nonzero(aerial.markings) * info.resolution**2 == pytest.approx(painted, rel=0.05)
    # the map carries the paper's noise: glare over the road that saturates, and white clutter off the road
    on_road = [g for g in aerial.glare if np.min(np.linalg.norm(track.xy - [g.x, g.y], axis=1)) < world.road.half_width]
    assert on_road
    r, c = _pixel(info, np.array([on_road[0].x, on_road[0].y]))
    assert aerial.image[r, c].min() > 235
    assert world.clutter.boxes and world.clutter.cables


# ---------------------------------------------------------------- onboard geometry


def _ahead_on_line(world: World, pose: np.ndarray, ahead: float, offset: float) -> np.ndarray:
    """World point on the line at lateral offset of the centreline, about `ahead` metres in front of pose."""
    target = transform_points(pose, np.array([[ahead, 0.0]]))[0]
    i = int(np.argmin(np.linalg.norm(world.track.xy - target, axis=1)))
    return world.track.offset_points(offset)[i]


@pytest.mark.parametrize("distortion", [(0.0, 0.0, 0.0, 0.0, 0.0), (-0.28, 0.09, 0.0005, -0.0004, 0.0)])
def test_onboard_marking_mask_matches_the_camera_projection(world: World, camera: Camera, distortion: tuple) -> None:
    cam = replace(camera, intrinsics=replace(camera.intrinsics, distortion=distortion))
    run = drive(world.track, world.road, DriveSpec(n_frames=40), rng_for(0, "drive"))
    for i in (0, 25, 39):  # straight and curve
        pose = run.groundtruth.pose(i)
        mask = render_marking_mask(world, cam, pose)
        frame = render_frame(world, cam, pose)  # nominal mount, no noise
        for ahead in (0.6, 1.0):
            mark = _ahead_on_line(world, pose, ahead, -world.road.lane_width)  # the right solid line
            free = _ahead_on_line(world, pose, ahead, -world.road.lane_width / 2)  # centre of our lane
            (u, v), (fu, fv) = cam.vehicle_to_pixel(np.array([relative(pose, np.append(p, 0.0))[:2] for p in (mark, free)]))[0]
            r, c, fr, fc = round(v), round(u), round(fv), round(fu)
            assert 0 <= r < mask.shape[0] and 0 <= c < mask.shape[1] and 0 <= fr < mask.shape[0] and 0 <= fc < mask.shape[1]
            assert mask[r, c] == 255, (i, ahead)
            assert mask[fr, fc] == 0
            assert int(frame[r, c].mean()) > int(frame[fr, fc].mean()) + 50
    labels = render_marking_labels(world, cam, run.groundtruth.pose(0))
    assert set(np.unique(labels)) == {0, 1, 2}


def test_wobbled_mount_renders_as_the_replaced_camera(world: World, camera: Camera) -> None:
    pose = np.array([0.0, -1.25, 0.05])
    mount = wobbled_mount(camera.mount, np.array([0.8, -0.6]))
    hits = cast_rays(world, camera, pose, mount)
    uv = np.array([[320.0, 400.0], [100.0, 300.0], [600.0, 470.0]])
    ground, ok = replace(camera, mount=mount).pixel_to_ground(uv)
    assert ok.all()
    expect = transform_points(pose, ground)
    idx = (uv[:, 1] * camera.intrinsics.width + uv[:, 0]).astype(int)
    assert np.allclose(hits.xyz[idx, :2], expect, atol=2e-4)


def _views(world: World, camera: Camera) -> list[tuple[np.ndarray, object]]:
    """Poses with wobbled mounts: on a straight, in a curve, and facing a box from close by (walls everywhere)."""
    run = drive(world.track, world.road, DriveSpec(n_frames=400), rng_for(0, "drive"))
    box = world.clutter.boxes[1]
    a = np.arctan2(box.y, box.x)  # look outwards at a box from 0.7 m
    facing = np.array([box.x - 0.7 * np.cos(a), box.y - 0.7 * np.sin(a), a])
    poses = [run.groundtruth.pose(i) for i in (0, 150, 300)] + [facing]
    return [(p, wobbled_mount(camera.mount, np.array([0.6, -0.5]) * (-1) ** i)) for i, p in enumerate(poses)]


@pytest.mark.parametrize("distortion", [(0.0, 0.0, 0.0, 0.0, 0.0), (-0.28, 0.09, 0.0005, -0.0004, 0.0)])
def test_fast_renderer_draws_the_exact_picture(world: World, camera: Camera, distortion: tuple) -> None:
    """The homography path warps a pixel only if the exact ray cast agrees (floor or that wall, never a box), and its
    radiance matches the ray per pixel: mean |diff| < 0.01 grey level, 99.9 % within 1 level, none above 2."""
    cam = replace(camera, intrinsics=replace(camera.intrinsics, distortion=distortion))
    n_px = cam.intrinsics.width * cam.intrinsics.height
    saw_box = False
    for pose, mount in _views(world, cam):
        labels, in_view = sure_surfaces(world, cam, pixel_from_world(Camera(cam.intrinsics, mount), pose))
        labels = labels.ravel()
        hits = cast_rays(world, cam, pose, mount)
        expect = np.where(hits.kind == 0, 1, np.where(hits.kind == 1, 2 + hits.wall, 255))
        sure = labels > 0
        assert np.array_equal(labels[sure], expect[sure])
        assert set(np.unique(hits.box_index[hits.kind == 2])) <= set(in_view)  # boxes out of view are never hit
        saw_box |= bool(np.any(hits.kind == 2))
        assert np.count_nonzero(~sure & (hits.kind != 2)) < 0.03 * n_px  # besides boxes only thin outlines are cast
        diff = np.abs(render_scene(world, cam, pose, mount, renderer="fast") - render_scene(world, cam, pose, mount, "exact"))
        assert diff.mean() < 0.01 and np.percentile(diff, 99.9) <= 1.0 and diff.max() <= 2.0, (diff.mean(), diff.max())
    assert saw_box


def test_fast_frames_give_the_same_lane_points(world: World, camera: Camera) -> None:
    """Whole frames (blur, exposure, noise with the same seed) and the marking points extracted from them."""
    from scipy.spatial import cKDTree

    from lanebench.camera import BevSpec, BirdsEyeView
    from lanebench.features.onboard import OnboardExtractor

    extractor = OnboardExtractor(BirdsEyeView(camera, BevSpec()))
    for i, (pose, mount) in enumerate(_views(world, camera)[:3]):
        frames = [render_frame(world, camera, pose, mount=mount, rng=rng_for(0, "sensor", i), renderer=r) for r in RENDERERS]
        diff = np.abs(frames[0].astype(int) - frames[1].astype(int))
        assert diff.mean() < 0.02 and np.mean(diff > 1) < 1e-3, (diff.mean(), np.mean(diff > 1))
        a, b = (extractor.extract(f).points for f in frames)
        assert len(a) > 200 and abs(len(a) - len(b)) <= 0.01 * len(a)
        for p, q in ((a, b), (b, a)):  # every point has a partner within a tenth of the BEV resolution
            assert np.mean(cKDTree(q).query(p)[0] < 0.1 * BevSpec().resolution) > 0.99


# ---------------------------------------------------------------- drive and odometry


def test_drive_follows_the_right_lane_with_drifting_odometry() -> None:
    track, road = make_track("oval"), RoadSpec()
    spec = DriveSpec(n_frames=120)
    run = drive(track, road, spec, rng_for(0, "drive"))
    gt, odom = run.groundtruth, run.odometry
    lane = lane_centre(track, road)
    d = np.min(np.linalg.norm(gt.poses[:, None, :2] - lane.xy[None, :, :], axis=2), axis=1)
    assert d.max() < 4 * spec.wander and d.std() > 0.2 * spec.wander  # wanders, but stays in the lane
    steps = np.linalg.norm(np.diff(gt.poses[:, :2], axis=0), axis=1)
    assert np.allclose(steps, spec.speed / spec.fps, rtol=0.02)
    assert np.allclose(np.diff(gt.timestamp), 1 / spec.fps)
    assert np.allclose(odom.pose(0), 0.0)
    o_steps = np.linalg.norm(np.diff(odom.poses[:, :2], axis=0), axis=1)
    assert np.median(o_steps / steps) == pytest.approx(1 + spec.odom_scale_error, abs=0.005)
    assert len(drive(track, road, DriveSpec(), rng_for(0, "drive")).groundtruth) == round(lane.length / 0.5 * 10)


# ---------------------------------------------------------------- recordings


def test_generated_recording_loads_with_matching_counts(tmp_path: Path) -> None:
    cfg = SyntheticConfig(**FAST)
    rec = load_recording(generate_recording(cfg, tmp_path / "rec", progress=False))
    assert len(rec) == 3 and len(rec.groundtruth) == 3 and len(rec.odometry) == 3
    assert rec.camera == cfg.camera()  # the nominal mount, not the wobbled one
    assert rec.lane_width == cfg.lane_width
    assert np.allclose(rec.initial_pose, rec.groundtruth.pose(0))
    assert rec.map_info.resolution == cfg.map_resolution
    truth = rec.root / "truth"
    mask = read_image(truth / "map_markings.png")
    assert mask.shape[:2] == (rec.map_info.height, rec.map_info.width)
    labels = read_image(truth / "map_labels.png")[..., 0]
    assert set(np.unique(labels)) == {0, 1, 2}
    assert rec.image(0).shape == (480, 640, 3)


def test_same_seed_same_bytes_different_seed_different(tmp_path: Path) -> None:
    a = generate_recording(SyntheticConfig(**FAST), tmp_path / "a", progress=False, workers=1)
    b = generate_recording(SyntheticConfig(**FAST), tmp_path / "b", progress=False, workers=3)  # threads change no byte
    c = generate_recording(SyntheticConfig(**FAST, seed=1), tmp_path / "c", progress=False)
    for name in ("frames/000002.jpg", "map.png", "groundtruth.csv", "odometry.csv", "dataset.yaml"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    for name in ("frames/000002.jpg", "map.png"):
        assert (a / name).read_bytes() != (c / name).read_bytes(), name


def test_config_is_validated_and_hashed() -> None:
    with pytest.raises(ConfigError, match="track"):
        SyntheticConfig(track="figure8")
    with pytest.raises(ConfigError, match="dash_drop"):
        SyntheticConfig(dash_drop=1.5)
    with pytest.raises(ConfigError, match="renderer"):
        SyntheticConfig(renderer="raytrace")
    base = SyntheticConfig()
    assert recording_key(base) == recording_key(SyntheticConfig.from_dict(base.to_dict()))
    assert recording_key(base) != recording_key(SyntheticConfig(dash_drop=0.2))


def test_cached_recording_is_reused_and_never_left_half_written(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = SyntheticConfig(**FAST)
    real = gen.generate_recording

    def broken(cfg: SyntheticConfig, out_dir: Path, **kwargs: object) -> Path:
        (Path(out_dir) / "frames").mkdir(parents=True)
        (Path(out_dir) / "dataset.yaml").write_text("name: half\n")
        raise KeyboardInterrupt

    monkeypatch.setattr(gen, "generate_recording", broken)
    with pytest.raises(KeyboardInterrupt):
        cached_recording(cfg, tmp_path)
    assert list(tmp_path.iterdir()) == []  # neither the final folder nor the temp folder survive

    monkeypatch.setattr(gen, "generate_recording", real)
    path = cached_recording(cfg, tmp_path, progress=False)
    assert path.name == recording_key(cfg) and len(load_recording(path)) == 3

    def must_not_run(*args: object, **kwargs: object) -> Path:
        raise AssertionError("a complete cached recording was generated again")

    monkeypatch.setattr(gen, "generate_recording", must_not_run)
    assert cached_recording(cfg, tmp_path) == path
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_max_frames_generates_a_prefix_that_never_stands_in_for_the_whole_run(tmp_path: Path) -> None:
    from omegaconf import OmegaConf

    from lanebench.datasets import load_dataset

    world = {**FAST, "n_frames": None, "laps": 0.006}  # a run of a few frames, defined by laps
    cfg = SyntheticConfig(**world)
    total = gen.run_length(cfg)
    assert 3 < total < 10
    dataset = OmegaConf.create({"kind": "synthetic", "cache_dir": str(tmp_path), "max_frames": 2, "world": world})
    first = load_dataset(dataset, progress=False).root  # dataset.max_frames=2 generates two frames only
    assert first.name == f"{recording_key(cfg)}-first2" and len(load_recording(first)) == 2
    assert cached_recording(cfg, tmp_path, frames=1) == first  # a longer prefix serves a shorter request
    whole = cached_recording(cfg, tmp_path, progress=False)  # the whole run is generated, not the prefix reused
    assert whole.name == recording_key(cfg)
    rec_p, rec_w = load_recording(first), load_recording(whole)
    assert len(rec_w) == total
    assert rec_p.extra["synthetic"]["frames_written"] == 2 and rec_w.extra["synthetic"]["frames_written"] == total
    for name in ("frames/000000.jpg", "frames/000001.jpg", "map.png"):  # the prefix is the whole run's beginning
        assert (first / name).read_bytes() == (whole / name).read_bytes(), name
    assert np.array_equal(rec_p.groundtruth.poses, rec_w.groundtruth.poses[:2])
    assert np.array_equal(rec_p.odometry.poses, rec_w.odometry.poses[:2])
    wobble = [np.loadtxt(r / "truth" / "mount_wobble.csv", delimiter=",", skiprows=1, ndmin=2) for r in (first, whole)]
    assert np.array_equal(wobble[0], wobble[1][:2])
    assert cached_recording(cfg, tmp_path, frames=3) == whole  # once the whole run exists, every request uses it
    assert cached_recording(cfg, tmp_path, frames=50) == whole
    with pytest.raises(ConfigError, match="max_frames"):
        cached_recording(replace(cfg, seed=5), tmp_path, frames=0)
