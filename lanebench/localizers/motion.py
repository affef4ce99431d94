"""Motion prediction with a covariance that grows with the distance and turn driven.

`odometry` composes the recording's odometry increments; `constant_velocity` repeats a filtered
body twist (a Kalman filter on pose and twist); `none` keeps the last pose (the paper); `auto` is
odometry when the recording has it, else constant velocity. The noise follows AMCL's odometry
model: per-step standard deviations proportional to the translation and rotation of the step,
plus a floor per second for what the step itself cannot show (a start, a stop).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from lanebench.errors import require
from lanebench.geometry import compose, wrap_angle


class Motion(StrEnum):
    AUTO = "auto"
    ODOMETRY = "odometry"
    CONSTANT_VELOCITY = "constant_velocity"
    NONE = "none"


@dataclass(frozen=True)
class MotionNoise:
    """Standard deviations of one prediction step (AMCL's alpha parameters, in metres and radians)."""

    trans_per_m: float = 0.05  # translation std per metre driven
    rot_per_rad: float = 0.05  # heading std per radian turned
    rot_per_m: float = 0.02  # heading std per metre driven
    trans_per_s: float = 0.01  # translation std per second whatever the step (unseen accelerations)
    rot_per_s: float = 0.01  # heading std per second
    start_speed: float = 1.0  # m/s std of the speed before any motion has been seen (constant velocity's first step)

    def validate(self, prefix: str) -> None:
        for k, v in vars(self).items():
            require(np.isfinite(v) and v >= 0, f"{prefix}.{k}", f"must be a finite number >= 0, got {v}")


def step_covariance(step: np.ndarray, dt: float, noise: MotionNoise) -> np.ndarray:
    """3x3 covariance of a motion step (dx, dy, dyaw) expressed in the frame it starts from."""
    dist = float(np.hypot(step[0], step[1]))
    turn = abs(float(step[2]))
    s_t = noise.trans_per_m * dist + noise.trans_per_s * dt
    s_r = noise.rot_per_rad * turn + noise.rot_per_m * dist + noise.rot_per_s * dt
    return np.diag([s_t**2, s_t**2, s_r**2])


def composition_jacobians(pose: np.ndarray, step: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(d(pose ∘ step)/d pose, d(pose ∘ step)/d step), both 3x3; the second is the pose's rotation."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    f = np.array([[1.0, 0.0, -s * step[0] - c * step[1]], [0.0, 1.0, c * step[0] - s * step[1]], [0.0, 0.0, 1.0]])
    g = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return f, g


def propagate(pose: np.ndarray, cov: np.ndarray, step: np.ndarray, step_cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose ∘ step and its first-order covariance (Jacobians of the SE(2) composition)."""
    f, g = composition_jacobians(pose, step)
    return compose(pose, step), f @ cov @ f.T + g @ step_cov @ g.T


@dataclass(frozen=True)
class _Prediction:
    """A constant-velocity prediction: the joint mean and covariance of (pose, body twist) it made."""

    timestamp: float
    pose: np.ndarray  # (3,) predicted pose
    velocity: np.ndarray  # (3,) body twist (vx, vy, yaw rate) per second
    joint: np.ndarray  # (6, 6) covariance of (pose, twist)


@dataclass
class MotionModel:
    """Predicts the next pose from odometry or from a filtered velocity.

    Constant velocity is a Kalman filter on (pose, body twist): the twist is a random walk
    (`trans_per_s`, `rot_per_s` per square-root second) and each registration informs the pose only,
    so the twist moves by the correction times the pose-twist correlation. A correction along a
    direction the markings barely constrain is then mostly prior and barely moves the twist; taking
    the twist as the difference of the last two estimates instead integrates every such error.
    """

    kind: Motion
    odometry_noise: MotionNoise
    velocity_noise: MotionNoise

    def __post_init__(self) -> None:
        self.reset()

    def resolve(self, has_odometry: bool) -> Motion:
        """The model actually used (auto -> odometry when the recording has it)."""
        if self.kind == Motion.AUTO:
            return Motion.ODOMETRY if has_odometry else Motion.CONSTANT_VELOCITY
        return self.kind

    def reset(self) -> None:
        n = self.velocity_noise
        self._velocity = np.zeros(3)
        self._velocity_cov = np.diag([n.start_speed**2, n.start_speed**2, n.rot_per_s**2])
        self._cross = np.zeros((3, 3))  # covariance of the last pose estimate with the twist
        self._prediction: _Prediction | None = None
        self._last_t: float | None = None
        self._updates = 0

    @property
    def knows_velocity(self) -> bool:
        """True once a constant-velocity prediction has been corrected by an estimate."""
        return self._updates > 0

    @property
    def velocity(self) -> np.ndarray:
        """The filtered body twist (vx, vy, yaw rate) per second."""
        return self._velocity.copy()

    def observe(self, timestamp: float, pose: np.ndarray, cov: np.ndarray | None = None) -> None:
        """Take this frame's estimate (and its covariance; None: exact): the twist follows the correction."""
        pred = self._prediction
        self._prediction = None
        self._last_t = float(timestamp)
        if pred is None or pred.timestamp != timestamp:
            self._cross = np.zeros((3, 3))
            return
        c = np.zeros((3, 3)) if cov is None else np.asarray(cov, dtype=np.float64)
        p_pp, p_pv, p_vv = pred.joint[:3, :3], pred.joint[:3, 3:], pred.joint[3:, 3:]
        gain = np.linalg.solve(p_pp, p_pv).T  # twist from pose: cov_vp cov_pp^-1
        correction = np.asarray(pose, dtype=np.float64) - pred.pose
        correction[2] = float(wrap_angle(correction[2]))
        self._velocity = pred.velocity + gain @ correction
        self._velocity_cov = p_vv - gain @ p_pv + gain @ c @ gain.T
        self._cross = c @ gain.T
        self._updates += 1

    def widen(self, factor: float) -> None:
        """The last prediction was too confident by `factor` in variance (an innovation outlier): pose and
        twist alike, so that the twist follows the larger correction (entering a bend)."""
        if self._prediction is not None:
            pred = self._prediction
            self._prediction = _Prediction(pred.timestamp, pred.pose, pred.velocity, pred.joint * factor)

    def predict(
        self, pose: np.ndarray, cov: np.ndarray, timestamp: float, odometry_step: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(predicted pose, covariance) at `timestamp` from the last estimate `pose` with covariance `cov`."""
        dt = timestamp - self._last_t if self._last_t is not None else 0.0
        kind = self.resolve(odometry_step is not None)
        if kind == Motion.ODOMETRY:
            require(odometry_step is not None, "localizer.motion", "odometry needs odometry.csv in the recording")
            assert odometry_step is not None
            return propagate(pose, cov, odometry_step, step_covariance(odometry_step, dt, self.odometry_noise))
        if kind == Motion.NONE:
            zero = np.zeros(3)
            return propagate(pose, cov, zero, step_covariance(zero, dt, self.velocity_noise))
        return self._predict_velocity(np.asarray(pose, dtype=np.float64), np.asarray(cov, dtype=np.float64), timestamp, dt)

    def _predict_velocity(self, pose: np.ndarray, cov: np.ndarray, timestamp: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Constant twist over `dt`: the joint (pose, twist) prediction of the Kalman filter."""
        n = self.velocity_noise
        step = self._velocity * dt
        f, g = composition_jacobians(pose, step)
        jac = np.block([[f, g * dt], [np.zeros((3, 3)), np.eye(3)]])
        joint = np.block([[cov, self._cross], [self._cross.T, self._velocity_cov]])
        slip = step_covariance(step, dt, MotionNoise(n.trans_per_m, n.rot_per_rad, n.rot_per_m, 0.0, 0.0))
        walk = np.diag([n.trans_per_s**2, n.trans_per_s**2, n.rot_per_s**2]) * dt  # twist random walk
        noise = np.zeros((6, 6))
        noise[:3, :3] = g @ (slip + walk * dt**2 / 3.0) @ g.T
        noise[:3, 3:] = g @ walk * dt / 2.0
        noise[3:, :3] = noise[:3, 3:].T
        noise[3:, 3:] = walk
        joint = jac @ joint @ jac.T + noise
        predicted = compose(pose, step)
        self._prediction = _Prediction(float(timestamp), predicted, self._velocity.copy(), joint)
        return predicted, joint[:3, :3].copy()
