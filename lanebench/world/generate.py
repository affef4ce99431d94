"""Generate complete synthetic recordings (the shared folder format plus ground truth) and cache them by config hash."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import tempfile
import time
from collections import deque
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from lanebench.camera import Camera, Intrinsics, Mount
from lanebench.errors import require
from lanebench.recording import Trajectory, write_recording
from lanebench.world.aerial import AerialMap, AerialStyle, render_aerial
from lanebench.world.camera_render import RENDERERS, ray_grid, render_frame
from lanebench.world.clutter import ClutterSpec
from lanebench.world.drive import DriveSpec, Run, drive, frame_count, lane_centre
from lanebench.world.floor import FloorStyle
from lanebench.world.markings import MARKING_COLOURS, RoadSpec
from lanebench.world.noise import rng_for
from lanebench.world.photometric import Exposure, OnboardStyle
from lanebench.world.scene import World, WorldSpec, build_world
from lanebench.world.schedules import exposure_schedule, wobble_schedule, wobbled_mount
from lanebench.world.track import TRACK_NAMES, make_track

GENERATOR_VERSION = "3"  # bump whenever the same config renders other bytes (2: homography renderer, 3: numpy noise)
COMPLETE_MARKER = ".lanebench-complete"
# fields added after version 3 and their defaults (which render what version 3 rendered): see SyntheticConfig.to_dict
_LATER_FIELDS: dict[str, Any] = {
    "track_scale": 1.0,
    "centre_width": None,
    "centre_colour": "white",
    "floor_bgr": (108.0, 118.0, 128.0),
    "joint_spacing": 2.4,
    "floor_grain": 7.0,
}
TRUTH_DIR = "truth"


@dataclass(frozen=True)
class SyntheticConfig:
    """Every knob of a synthetic recording; everything is deterministic from `seed`."""

    name: str = ""  # recording name ("" = synthetic-<track>-seed<seed>)
    seed: int = 0
    # track and paint
    track: str = "oval"
    track_scale: float = 1.0  # the layout enlarged this many times (the road preset: full size)
    lane_width: float = 0.30  # metres between adjacent marking centres
    line_width: float = 0.025
    dash_length: float = 0.15
    gap_length: float = 0.15
    dash_drop: float = 0.0  # fraction of centre dashes missing (worn paint), in the world and so in both views
    centre_width: float | None = None  # width of the centre dashes (None: line_width)
    centre_colour: str = "white"  # white | yellow
    # world around the track
    ground_resolution: float = 0.0025  # metres per texel of the true floor the camera sees
    room_margin: float = 1.4  # metres from the outer paint edge to the walls
    n_boxes: int = 4
    wall_strip: bool = True
    pipe: bool = True
    cable: bool = True
    floor_bgr: tuple[float, ...] = (108.0, 118.0, 128.0)  # the bare floor's colour
    floor_grain: float = 7.0  # std (grey levels) of the floor's fine grain
    joint_spacing: float = 2.4  # metres between floor joints / tile seams (0 = none)
    # aerial map
    map_resolution: float = 0.005  # metres per map pixel
    map_margin: float = 0.6  # metres of floor around the outer paint edge
    n_glare: int = 7
    glare_strength: float = 0.5  # 1.0 saturates reflection cores into holes in the tape
    illumination_gradient: float = 0.25
    mosaic_patches: float = 0.04
    map_blur: float = 0.6  # pixels
    map_jpeg_quality: int = 82  # 0 = no JPEG softening
    # onboard camera (camera.yaml gets exactly these)
    image_width: int = 640
    image_height: int = 480
    fx: float = 400.0
    fy: float = 400.0
    cx: float = 320.0
    cy: float = 240.0
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    mount_x: float = 0.10
    mount_y: float = 0.0
    mount_z: float = 0.18
    mount_pitch_deg: float = 22.0
    mount_yaw_deg: float = 0.0
    mount_roll_deg: float = 0.0
    # onboard image degradations
    wobble_deg: float = 0.7  # bound of the unmodelled per-frame pitch / roll of the camera
    exposure_strength: float = 1.0  # 0 = fixed exposure
    noise_strength: float = 1.0  # 0 = no sensor noise
    read_noise: float = 2.0
    shot_noise: float = 0.35
    blur_sigma: float = 0.7
    vignetting: float = 0.25
    frame_format: str = "jpg"  # frames/*.jpg (like most cameras) or lossless png (about 6x larger)
    frame_jpeg_quality: int = 95
    renderer: str = "fast"  # fast: homography warps of floor and walls; exact: a ray per pixel (same picture within 1 grey level)
    # the run
    speed: float = 0.5  # m/s
    fps: float = 30.0
    n_frames: int | None = None  # overrides laps when set
    laps: float = 1.0
    start_s: float = 0.0
    speed_variation: float = 0.0
    wander: float = 0.025  # std (m) of the lateral wander in the lane
    wander_wavelength: float = 4.0
    odom_scale_error: float = 0.02
    odom_yaw_bias: float = 0.004  # rad/s
    odom_trans_noise: float = 0.01
    odom_yaw_noise: float = 0.002

    def __post_init__(self) -> None:
        require(self.track in TRACK_NAMES, "track", f"unknown track {self.track!r}; choose one of {', '.join(TRACK_NAMES)}")
        require(self.lane_width > self.line_width > 0, "lane_width", "needs lane_width > line_width > 0")
        require(self.track_scale > 0, "track_scale", f"must be > 0, got {self.track_scale}")
        require(self.centre_width is None or self.centre_width > 0, "centre_width", f"must be > 0, got {self.centre_width}")
        require(self.centre_colour in MARKING_COLOURS, "centre_colour", f"must be one of {', '.join(MARKING_COLOURS)}")
        require(len(self.floor_bgr) == 3, "floor_bgr", f"needs 3 values (blue, green, red), got {list(self.floor_bgr)}")
        require(self.dash_length > 0 and self.gap_length >= 0, "dash_length", "dash_length must be > 0 and gap_length >= 0")
        require(0.0 <= self.dash_drop <= 1.0, "dash_drop", f"must be within [0, 1], got {self.dash_drop}")
        for key in ("ground_resolution", "map_resolution", "fx", "fy", "mount_z", "speed", "fps", "laps"):
            require(getattr(self, key) > 0, key, f"must be > 0, got {getattr(self, key)}")
        require(self.image_width > 0 and self.image_height > 0, "image_width", "image size must be positive")
        require(self.n_frames is None or self.n_frames >= 1, "n_frames", f"must be >= 1 or null, got {self.n_frames}")
        require(len(self.distortion) in (4, 5, 8), "distortion", "needs 4, 5 or 8 OpenCV coefficients")
        require(0 <= self.map_jpeg_quality <= 100, "map_jpeg_quality", "must be within [0, 100]")
        require(self.frame_format in ("jpg", "png"), "frame_format", f"must be 'jpg' or 'png', got {self.frame_format!r}")
        require(1 <= self.frame_jpeg_quality <= 100, "frame_jpeg_quality", "must be within [1, 100]")
        require(self.renderer in RENDERERS, "renderer", f"must be one of {', '.join(RENDERERS)}, got {self.renderer!r}")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SyntheticConfig:
        """Build from a plain mapping (e.g. a Hydra node); unknown keys are an error."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        require(not unknown, unknown[0] if unknown else "", "unknown synthetic config key")
        values = dict(data)
        for key in ("distortion", "floor_bgr"):
            if key in values:
                values[key] = tuple(float(d) for d in values[key])
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON/YAML-safe mapping of every field; a field added after generator version 3 is left out while
        it has its default, so the recordings made before it keep their config hash and their truth/config.yaml."""
        d = asdict(self)
        for key, default in _LATER_FIELDS.items():
            if d[key] == default:
                del d[key]
        d["distortion"] = list(self.distortion)
        if "floor_bgr" in d:
            d["floor_bgr"] = list(self.floor_bgr)
        return d

    @property
    def recording_name(self) -> str:
        """The name written to dataset.yaml."""
        return self.name or f"synthetic-{self.track}-seed{self.seed}"

    def road(self) -> RoadSpec:
        """Road cross-section and paint pattern."""
        return RoadSpec(
            self.lane_width,
            self.line_width,
            self.dash_length,
            self.gap_length,
            self.dash_drop,
            self.centre_width,
            self.centre_colour,
        )

    def world_spec(self) -> WorldSpec:
        """Everything that defines the physical world."""
        clutter = ClutterSpec(n_boxes=self.n_boxes, wall_strip=self.wall_strip, pipe=self.pipe, cable=self.cable)
        floor = FloorStyle(base_bgr=tuple(self.floor_bgr), grain=self.floor_grain, joint_spacing=self.joint_spacing)  # type: ignore[arg-type]
        return WorldSpec(
            self.track, self.road(), floor, clutter, self.ground_resolution, self.room_margin, self.seed, self.track_scale
        )

    def aerial_style(self) -> AerialStyle:
        """How the drone map is captured and degraded."""
        return AerialStyle(
            self.map_resolution,
            self.map_margin,
            self.n_glare,
            self.glare_strength,
            self.illumination_gradient,
            self.mosaic_patches,
            self.map_blur,
            self.map_jpeg_quality,
        )

    def camera(self) -> Camera:
        """The nominal onboard camera (written to camera.yaml)."""
        intr = Intrinsics(self.image_width, self.image_height, self.fx, self.fy, self.cx, self.cy, tuple(self.distortion))
        mount = Mount(self.mount_x, self.mount_y, self.mount_z, self.mount_pitch_deg, self.mount_yaw_deg, self.mount_roll_deg)
        return Camera(intr, mount)

    def onboard_style(self) -> OnboardStyle:
        """Optical and sensor effects of the onboard camera."""
        return OnboardStyle(self.blur_sigma, self.vignetting, self.read_noise, self.shot_noise, self.noise_strength)

    def drive_spec(self) -> DriveSpec:
        """Speed, run length, wander and odometry errors."""
        return DriveSpec(
            self.speed,
            self.fps,
            self.n_frames,
            self.laps,
            self.start_s,
            self.speed_variation,
            self.wander,
            self.wander_wavelength,
            self.odom_scale_error,
            self.odom_yaw_bias,
            self.odom_trans_noise,
            self.odom_yaw_noise,
        )


def config_hash(cfg: SyntheticConfig) -> str:
    """Hex digest of the config and the generator version: equal digests mean byte-identical recordings."""
    payload = json.dumps({"version": GENERATOR_VERSION, "config": cfg.to_dict()}, sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()


def recording_key(cfg: SyntheticConfig) -> str:
    """Folder name of a cached recording: track, seed and a short config hash."""
    return f"{cfg.track}-seed{cfg.seed}-{config_hash(cfg)[:16]}"


def simulate_run(cfg: SyntheticConfig, world: World) -> Run:
    """Ground truth and odometry of the configured run in this world."""
    return drive(world.track, world.road, cfg.drive_spec(), rng_for(cfg.seed, "drive"))


def camera_schedules(cfg: SyntheticConfig, n: int) -> tuple[list[Exposure], np.ndarray]:
    """Per-frame auto-exposure states and (pitch, roll) mount wobble in degrees for n frames."""
    exposures = exposure_schedule(n, cfg.fps, cfg.exposure_strength, rng_for(cfg.seed, "exposure"))
    return exposures, wobble_schedule(n, cfg.fps, cfg.wobble_deg, rng_for(cfg.seed, "wobble"))


def run_length(cfg: SyntheticConfig) -> int:
    """Frames of the configured run (n_frames, or enough for `laps` laps), without building the world."""
    return frame_count(lane_centre(make_track(cfg.track, scale=cfg.track_scale), cfg.road()), cfg.drive_spec())


def default_workers() -> int:
    """Render threads: the cores this process may use, at most 4."""
    return max(1, min(4, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1))


def frame_stream(
    cfg: SyntheticConfig, world: World, run: Run, exposures: list[Exposure], wobble: np.ndarray, n: int, workers: int = 1
) -> Iterator[np.ndarray]:
    """The first n onboard frames of the run, in order (wobbled mount, exposure drift, sensor noise).

    Frames are independent (each has its own random stream), so worker threads render them ahead of the
    consumer; OpenCV and numpy release the GIL in the heavy calls. The bytes do not depend on `workers`.
    """
    camera = cfg.camera()
    style = cfg.onboard_style()
    ray_grid(camera)  # build the shared per-camera caches once, before the threads start

    def render(i: int) -> np.ndarray:
        return render_frame(
            world,
            camera,
            run.groundtruth.pose(i),
            mount=wobbled_mount(camera.mount, wobble[i]),
            exposure=exposures[i],
            style=style,
            rng=rng_for(cfg.seed, "sensor", i),
            renderer=cfg.renderer,
        )

    if workers <= 1:
        yield from (render(i) for i in range(n))
        return
    pool = ThreadPoolExecutor(workers, thread_name_prefix="lanebench-render")
    try:
        ahead: deque = deque()
        for i in range(n):
            ahead.append(pool.submit(render, i))
            if len(ahead) > 2 * workers:  # bounded look-ahead keeps memory flat
                yield ahead.popleft().result()
        while ahead:
            yield ahead.popleft().result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _progress(frames: Iterator[np.ndarray], total: int, desc: str, enabled: bool) -> Iterator[np.ndarray]:
    """Wrap the frame stream in a tqdm bar when enabled and tqdm is importable."""
    if not enabled:
        return frames
    try:
        from tqdm import tqdm
    except ImportError:  # progress is a nicety, never a requirement
        return frames
    return iter(tqdm(frames, total=total, desc=desc, unit="frame", leave=False))


def _write_truth(root: Path, cfg: SyntheticConfig, aerial: AerialMap, wobble: np.ndarray) -> dict[str, str]:
    """Ground-truth extras under truth/: aerial marking mask and labels, per-frame mount wobble, the config."""
    truth = root / TRUTH_DIR
    truth.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(truth / "map_markings.png"), aerial.markings)
    cv2.imwrite(str(truth / "map_labels.png"), aerial.labels)
    with (truth / "mount_wobble.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "pitch_offset_deg", "roll_offset_deg"])
        for i, (p, r) in enumerate(wobble):
            w.writerow([i, f"{p:.6f}", f"{r:.6f}"])
    (truth / "config.yaml").write_text(yaml.safe_dump({"generator_version": GENERATOR_VERSION, **cfg.to_dict()}, sort_keys=False))
    return {
        "map_markings": f"{TRUTH_DIR}/map_markings.png",
        "map_labels": f"{TRUTH_DIR}/map_labels.png",
        "mount_wobble": f"{TRUTH_DIR}/mount_wobble.csv",
        "config": f"{TRUTH_DIR}/config.yaml",
    }


def _prefix(traj: Trajectory, n: int) -> Trajectory:
    """The first n poses of a trajectory."""
    return Trajectory(traj.frame[:n], traj.timestamp[:n], traj.x[:n], traj.y[:n], traj.yaw[:n])


def generate_recording(
    cfg: SyntheticConfig, out_dir: Path | str, *, progress: bool = True, frames: int | None = None, workers: int | None = None
) -> Path:
    """Write the recording for cfg into out_dir (frames streamed); returns out_dir.

    frames: write only the first `frames` frames of the configured run (the same bytes as those frames of the
    whole run: the run, its schedules and each frame's noise are drawn for the whole run). workers: render
    threads (default `default_workers()`); they change the speed, never the bytes.
    """
    out = Path(out_dir)
    previous_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # parallel over frames instead: OpenCV's own pool stalls when another process holds a core
    try:
        world = build_world(cfg.world_spec())
        aerial = render_aerial(world, cfg.aerial_style(), rng_for(cfg.seed, "aerial"))
        run = simulate_run(cfg, world)
        total = len(run.groundtruth)
        n = total if frames is None else min(int(frames), total)
        require(n >= 1, "frames", f"must be >= 1, got {frames}")
        gt, odometry = _prefix(run.groundtruth, n), _prefix(run.odometry, n)
        exposures, wobble = camera_schedules(cfg, total)
        truth = _write_truth(out, cfg, aerial, wobble[:n])
        stream = frame_stream(cfg, world, run, exposures, wobble, n, workers or default_workers())
        write_recording(
            out,
            name=cfg.recording_name,
            map_image=aerial.image,
            resolution=aerial.grid.resolution,
            origin=aerial.grid.origin,
            camera=cfg.camera(),
            frames=_progress(stream, n, cfg.recording_name, progress),
            timestamps=gt.timestamp,
            groundtruth=gt,
            odometry=odometry,
            initial_pose=gt.pose(0),
            lane_width=cfg.lane_width,
            frame_format=cfg.frame_format,
            jpeg_quality=cfg.frame_jpeg_quality,
            extra={
                "synthetic": {
                    "generator_version": GENERATOR_VERSION,
                    "config_hash": config_hash(cfg),
                    "track": cfg.track,
                    "seed": cfg.seed,
                    "frames_written": n,
                    "frames_in_run": total,
                },
                "truth": truth,
            },
        )
    finally:
        cv2.setNumThreads(previous_threads)
    return out


def _marker(cfg: SyntheticConfig, frames: int | None) -> str:
    """Content of the completion marker: the config hash, and for a prefix the number of frames it holds."""
    return config_hash(cfg) if frames is None else f"{config_hash(cfg)} first {frames}"


def is_complete(folder: Path, cfg: SyntheticConfig, frames: int | None = None) -> bool:
    """True if folder holds a finished recording of exactly this config (its marker names the config hash),
    of the whole run (frames None) or of exactly its first `frames` frames."""
    marker = folder / COMPLETE_MARKER
    return marker.is_file() and marker.read_text().strip() == _marker(cfg, frames)


def _cached_prefix(root: Path, cfg: SyntheticConfig, frames: int) -> Path | None:
    """The smallest finished prefix recording of cfg under root holding at least `frames` frames, if any."""
    key = recording_key(cfg)
    found = []
    for p in root.glob(f"{key}-first*"):
        n = p.name.removeprefix(f"{key}-first")
        if n.isdigit() and int(n) >= frames and is_complete(p, cfg, int(n)):
            found.append((int(n), p))
    return min(found)[1] if found else None


def cached_recording(cfg: SyntheticConfig, cache_root: Path | str, *, progress: bool = True, frames: int | None = None) -> Path:
    """The recording for cfg under cache_root, generated on first use into a temp folder and renamed into place.

    frames: only the first `frames` frames are needed. The whole run is used when it is cached; otherwise a
    prefix recording `<key>-first<N>` is made (or reused) with N = frames. A prefix never stands in for the
    whole run: its marker says how many frames it holds, and the whole run lives only under `<key>`.
    """
    root = Path(cache_root)
    final = root / recording_key(cfg)
    if is_complete(final, cfg):
        return final
    require(frames is None or frames >= 1, "dataset.max_frames", f"must be >= 1, got {frames}")
    prefix = None if frames is None or frames >= run_length(cfg) else int(frames)
    if prefix is not None:
        found = _cached_prefix(root, cfg, prefix) if root.is_dir() else None
        if found is not None:
            return found
        final = root / f"{final.name}-first{prefix}"
    root.mkdir(parents=True, exist_ok=True)
    _remove_stale_temps(root, final.name)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.tmp-", dir=root))
    try:
        generate_recording(cfg, tmp, progress=progress, frames=prefix)
        (tmp / COMPLETE_MARKER).write_text(_marker(cfg, prefix) + "\n")
        if final.exists() and not is_complete(final, cfg, prefix):
            shutil.rmtree(final)  # a folder without the marker was not made by us: never trust it
        try:
            os.rename(tmp, final)
        except OSError:
            if not is_complete(final, cfg, prefix):  # lost a race to a concurrent generator only if it finished
                raise
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def _remove_stale_temps(root: Path, key: str, max_age_s: float = 6 * 3600) -> None:
    """Delete temp folders of this key left by generators killed hours ago."""
    now = time.time()
    for p in root.glob(f".{key}.tmp-*"):
        try:
            if now - p.stat().st_mtime > max_age_s:
                shutil.rmtree(p, ignore_errors=True)
        except OSError:
            continue
