"""The vehicle's run: drive the right-hand lane with smooth lateral wander, and dead-reckon a drifting odometry."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lanebench.geometry import compose, relative, wrap_angle
from lanebench.recording import Trajectory
from lanebench.world.markings import RoadSpec
from lanebench.world.noise import smooth_series
from lanebench.world.track import Centreline


@dataclass(frozen=True)
class DriveSpec:
    """Speed, frame rate, run length, lateral wander and odometry error model."""

    speed: float = 0.5  # m/s
    fps: float = 10.0  # frames per second
    n_frames: int | None = None  # overrides laps when set
    laps: float = 1.0
    start_s: float = 0.0  # arc length along the centreline where the run starts
    speed_variation: float = 0.0  # relative std of a slow speed drift
    wander: float = 0.025  # std (m) of the smooth lateral offset from the lane centre
    wander_wavelength: float = 4.0  # typical wavelength (m) of the wander
    odom_scale_error: float = 0.02  # odometry over-reads distance by this fraction
    odom_yaw_bias: float = 0.004  # rad/s gyro bias integrated into the odometry heading
    odom_trans_noise: float = 0.01  # std of translation noise as a fraction of each step
    odom_yaw_noise: float = 0.002  # rad std of heading noise per step

    def __post_init__(self) -> None:
        if self.speed <= 0 or self.fps <= 0:
            raise ValueError(f"speed and fps must be > 0, got {self.speed}, {self.fps}")
        if self.n_frames is not None and self.n_frames < 1:
            raise ValueError(f"n_frames must be >= 1, got {self.n_frames}")


@dataclass(frozen=True, eq=False)
class Run:
    """Ground truth and odometry of one run, and the lane-centre path that was followed."""

    groundtruth: Trajectory
    odometry: Trajectory
    lane: Centreline


def lane_centre(track: Centreline, road: RoadSpec) -> Centreline:
    """Centre of the right-hand lane when driving counter-clockwise: the centreline offset right by lane_width / 2."""
    return track.offset(-road.lane_width / 2)


def frame_count(lane: Centreline, spec: DriveSpec) -> int:
    """Number of frames of the run: spec.n_frames, or enough frames to drive spec.laps laps of the lane."""
    if spec.n_frames is not None:
        return spec.n_frames
    return max(1, round(spec.laps * lane.length / spec.speed * spec.fps))


def _wander(distance: np.ndarray, spec: DriveSpec, rng: np.random.Generator) -> np.ndarray:
    """Smooth lateral offset (m) as a function of distance driven: three seeded sinusoids with std spec.wander."""
    wavelengths = spec.wander_wavelength * np.array([0.55, 1.0, 1.8]) * rng.uniform(0.8, 1.25, 3)
    amps = np.array([0.4, 1.0, 0.7]) * rng.uniform(0.7, 1.3, 3)
    phases = rng.uniform(0, 2 * np.pi, 3)
    w = np.sin(2 * np.pi * distance[:, None] / wavelengths[None, :] + phases[None, :]) @ amps
    return spec.wander * w / np.sqrt(np.sum(amps**2) / 2)


def _left(heading: np.ndarray) -> np.ndarray:
    """(N, 2) unit left normals of headings."""
    return np.column_stack([-np.sin(heading), np.cos(heading)])


def dead_reckon(gt: np.ndarray, fps: float, spec: DriveSpec, rng: np.random.Generator) -> np.ndarray:
    """(N, 3) odometry poses from gt increments with scale error, yaw-rate bias and noise, starting at (0, 0, 0)."""
    out = np.zeros_like(gt)
    n = len(gt)
    noise = rng.standard_normal((max(n - 1, 0), 3))
    for i in range(1, n):
        dx, dy, dyaw = relative(gt[i - 1], gt[i])
        step = np.hypot(dx, dy)
        inc = np.array(
            [
                dx * (1 + spec.odom_scale_error) + spec.odom_trans_noise * step * noise[i - 1, 0],
                dy * (1 + spec.odom_scale_error) + spec.odom_trans_noise * step * noise[i - 1, 1],
                dyaw + spec.odom_yaw_bias / fps + spec.odom_yaw_noise * noise[i - 1, 2],
            ]
        )
        out[i] = compose(out[i - 1], inc)
    return out


def drive(track: Centreline, road: RoadSpec, spec: DriveSpec, rng: np.random.Generator) -> Run:
    """Drive the right-hand lane counter-clockwise from spec.start_s; poses follow the tangent of the driven path."""
    lane = lane_centre(track, road)
    n = frame_count(lane, spec)
    wander_rng, speed_rng, odom_rng = rng.spawn(3)
    t = np.arange(n) / spec.fps
    v = spec.speed * (1.0 + spec.speed_variation * smooth_series(n, 3.0 * spec.fps, speed_rng))
    dist = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) / spec.fps)])
    # arc length of the offset lane grows by -offset * (heading change) relative to the centreline
    _, h_start = track.at(spec.start_s)
    d0 = spec.start_s + road.lane_width / 2 * (h_start[0] - track.heading[0])
    # the driven path (lane centre plus wander) is sampled densely and walked at the commanded speed along itself
    step = 0.005
    param = np.arange(0.0, dist[-1] * 1.2 + 1.0, step)
    xy, h = lane.at(d0 + param)
    path = xy + _wander(param, spec, wander_rng)[:, None] * _left(h)
    walked = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    u = np.interp(dist, walked, param)
    pos = np.column_stack([np.interp(u, param, path[:, 0]), np.interp(u, param, path[:, 1])])
    ahead = np.column_stack([np.interp(u + step, param, path[:, 0]), np.interp(u + step, param, path[:, 1])])
    behind = np.column_stack([np.interp(u - step, param, path[:, 0]), np.interp(u - step, param, path[:, 1])])
    yaw = np.arctan2(ahead[:, 1] - behind[:, 1], ahead[:, 0] - behind[:, 0])
    gt = np.column_stack([pos, wrap_angle(yaw)])
    odom = dead_reckon(gt, spec.fps, spec, odom_rng)
    odom[:, 2] = wrap_angle(odom[:, 2])
    frames = np.arange(n)
    return Run(Trajectory.from_poses(frames, t, gt), Trajectory.from_poses(frames, t, odom), lane)
