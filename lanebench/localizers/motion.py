"""Motion prediction with a covariance that grows with the distance and turn driven.

`odometry` composes the recording's odometry increments; `constant_velocity` repeats the last
estimated motion, scaled by the frame interval; `none` keeps the last pose (the paper); `auto` is
odometry when the recording has it, else constant velocity. The noise follows AMCL's odometry
model: per-step standard deviations proportional to the translation and rotation of the step,
plus a floor per second for what the step itself cannot show (a start, a stop).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from lanebench.errors import require
from lanebench.geometry import compose, relative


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


def propagate(pose: np.ndarray, cov: np.ndarray, step: np.ndarray, step_cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose ∘ step and its first-order covariance (Jacobians of the SE(2) composition)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    f = np.array([[1.0, 0.0, -s * step[0] - c * step[1]], [0.0, 1.0, c * step[0] - s * step[1]], [0.0, 0.0, 1.0]])
    g = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return compose(pose, step), f @ cov @ f.T + g @ step_cov @ g.T


@dataclass
class MotionModel:
    """Predicts the next pose from odometry or from the last two estimates."""

    kind: Motion
    odometry_noise: MotionNoise
    velocity_noise: MotionNoise
    _history: list[tuple[float, np.ndarray]] | None = None

    def resolve(self, has_odometry: bool) -> Motion:
        """The model actually used (auto -> odometry when the recording has it)."""
        if self.kind == Motion.AUTO:
            return Motion.ODOMETRY if has_odometry else Motion.CONSTANT_VELOCITY
        return self.kind

    def reset(self) -> None:
        self._history = []

    @property
    def knows_velocity(self) -> bool:
        """True once two estimates exist (constant velocity can extrapolate)."""
        return self._history is not None and len(self._history) == 2

    def observe(self, timestamp: float, pose: np.ndarray) -> None:
        """Remember an estimate (constant velocity extrapolates the last two)."""
        hist = self._history if self._history is not None else []
        self._history = [*hist[-1:], (float(timestamp), np.asarray(pose, dtype=np.float64).copy())]

    def predict(
        self, pose: np.ndarray, cov: np.ndarray, timestamp: float, odometry_step: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(predicted pose, covariance) at `timestamp` from the last estimate `pose` with covariance `cov`."""
        hist = self._history or []
        dt = timestamp - hist[-1][0] if hist else 0.0
        kind = self.resolve(odometry_step is not None)
        if kind == Motion.ODOMETRY:
            require(odometry_step is not None, "localizer.motion", "odometry needs odometry.csv in the recording")
            assert odometry_step is not None
            return propagate(pose, cov, odometry_step, step_covariance(odometry_step, dt, self.odometry_noise))
        if kind == Motion.CONSTANT_VELOCITY and len(hist) == 2:
            (t0, p0), (t1, p1) = hist
            ratio = dt / (t1 - t0) if t1 > t0 else 1.0
            step = relative(p0, p1) * ratio
            return propagate(pose, cov, step, step_covariance(step, dt, self.velocity_noise))
        zero = np.zeros(3)
        unseen = np.diag([(self.velocity_noise.start_speed * dt) ** 2] * 2 + [0.0]) if kind != Motion.NONE else 0.0
        return propagate(pose, cov, zero, step_covariance(zero, dt, self.velocity_noise) + unseen)
