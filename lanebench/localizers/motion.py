"""Motion prediction with a covariance that grows with the distance and turn driven.

`odometry` composes the recording's odometry increments, corrected by the odometry's calibration (a
yaw-rate bias, as a gyro has, and a distance scale error, as a worn tyre gives) that a Kalman filter on
pose and calibration learns from the fixes; `constant_velocity` repeats a filtered body twist (a Kalman
filter on pose and twist); `none` keeps the last pose (the paper); `auto` is odometry when the
recording has it, else constant velocity. The noise follows AMCL's odometry model: per-step standard
deviations proportional to the translation and rotation of the step, plus a floor per second for what
the step itself cannot show (a start, a stop).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np
from scipy.stats import chi2

from lanebench.errors import require
from lanebench.geometry import compose, wrap_angle
from lanebench.localizers.base import CALIBRATION_COLUMNS, FrameInput

if TYPE_CHECKING:
    from lanebench.features.bev_motion import BevMotion

TEXTURE_GATE = float(chi2.ppf(0.999, 3))  # squared Mahalanobis innovation of a texture step taken as possible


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
    yaw_bias: float = 0.0  # rad/s prior std of the odometry's yaw-rate bias, learnt from the fixes (0: not estimated)
    scale: float = 0.0  # prior std of the odometry's distance scale error, learnt from the fixes (0: not estimated)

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


@dataclass
class _Learnt:
    """Parameters the motion filter learns from the estimates (the body twist, or the odometry's
    calibration): their mean and covariance, and the last estimate's covariance with them."""

    mean: np.ndarray  # (n,)
    cov: np.ndarray  # (n, n)
    cross: np.ndarray  # (3, n) covariance of the last pose estimate with the parameters

    @classmethod
    def prior(cls, sigmas: list[float]) -> _Learnt:
        return cls(np.zeros(len(sigmas)), np.diag(np.square(sigmas)), np.zeros((3, len(sigmas))))

    def joint(self, cov: np.ndarray) -> np.ndarray:
        """Covariance of (the last pose estimate with covariance `cov`, the parameters)."""
        return np.block([[cov, self.cross], [self.cross.T, self.cov]])

    def follow(self, pred: _Prediction, pose: np.ndarray, cov: np.ndarray) -> None:
        """Take an estimate of the predicted pose: the parameters move by the correction times their
        correlation with the predicted pose (the Kalman update of the joint state; the estimate informs
        the pose only)."""
        p_pp, p_pv, p_vv = pred.joint[:3, :3], pred.joint[:3, 3:], pred.joint[3:, 3:]
        gain = np.linalg.solve(p_pp, p_pv).T  # parameters from pose: cov_vp cov_pp^-1
        correction = np.asarray(pose, dtype=np.float64) - pred.pose
        correction[2] = float(wrap_angle(correction[2]))
        self.mean = pred.params + gain @ correction
        self.cov = p_vv - gain @ p_pv + gain @ cov @ gain.T
        self.cross = cov @ gain.T

    def measure(self, m: TextureStep, dt: float) -> None:
        """Kalman update by the floor texture's step over `dt`, a direct measurement of the twist times `dt`, unless
        the twist says it is impossible (the innovation beyond TEXTURE_GATE: a correlation that locked on the
        wrong peak)."""
        innovation = m.step - dt * self.mean
        s_inv = np.linalg.inv(dt**2 * self.cov + m.covariance)
        if float(innovation @ s_inv @ innovation) > TEXTURE_GATE:
            return
        gain = self.cov * dt @ s_inv
        self.mean = self.mean + gain @ innovation
        kept = np.eye(len(self.mean)) - dt * gain
        self.cov = kept @ self.cov
        self.cross = self.cross @ kept.T


@dataclass(frozen=True)
class TextureStep:
    """The vehicle's step between two frames measured from the floor texture (`BevMotion.step`)."""

    step: np.ndarray  # (3,) dx, dy, dyaw in the earlier frame
    covariance: np.ndarray  # (3, 3)
    interval: float  # seconds between the two frames


@dataclass(frozen=True)
class _Prediction:
    """A prediction of the joint state: its pose, the parameters it used and the covariance of both."""

    timestamp: float
    kind: Motion  # constant velocity (parameters: the body twist) or odometry (its calibration)
    pose: np.ndarray  # (3,) predicted pose
    params: np.ndarray  # (3,) body twist (vx, vy, yaw rate) per second, or (2,) yaw-rate bias rad/s, scale error
    joint: np.ndarray  # covariance of (pose, parameters)


@dataclass
class MotionModel:
    """Predicts the next pose from odometry or from a filtered velocity.

    Odometry is a Kalman filter on (pose, calibration): the calibration is constant with the prior spread of
    `odometry_noise.yaw_bias` and `.scale` and, as the twist below, moves by a correction times its
    correlation with the pose: a heading fixed by the markings after a bend tells the yaw-rate bias, a
    longitudinal fix after some driving the scale. Where the markings leave a direction free (along one arc:
    heading and slide together) the correction is mostly prior and the calibration learns little from it;
    there its corrected odometry carries the pose.

    Constant velocity is a Kalman filter on (pose, body twist): the twist is a random walk
    (`trans_per_s`, `rot_per_s` per square-root second) and each registration informs the pose only,
    so the twist moves by the correction times the pose-twist correlation. A correction along a
    direction the markings barely constrain is then mostly prior and barely moves the twist; taking
    the twist as the difference of the last two estimates instead integrates every such error. Before
    any estimate, the floor texture's step measures the twist directly (`texture_step`).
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
        n, o = self.velocity_noise, self.odometry_noise
        self._twist = _Learnt.prior([n.start_speed, n.start_speed, n.rot_per_s])
        self._calibration = _Learnt.prior([o.yaw_bias, o.scale])  # yaw-rate bias (rad/s), distance scale error
        self._calibration_estimated = bool(self._calibration.cov.any())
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
        return self._twist.mean.copy()

    def calibration_columns(self, kind: Motion) -> dict[str, float]:
        """per_frame.csv's learnt odometry calibration (NaN unless this frame's prediction was calibrated odometry)."""
        learnt = kind == Motion.ODOMETRY and self._calibration_estimated
        bias, scale = self._calibration.mean if learnt else (np.nan, np.nan)
        return dict(zip(CALIBRATION_COLUMNS, (float(bias), float(scale)), strict=True))

    @property
    def calibration(self) -> np.ndarray:
        """The odometry's learnt calibration: (yaw-rate bias rad/s, distance scale error); odometry reads
        (1 + scale) x the distance and adds the bias to its yaw rate."""
        return self._calibration.mean.copy()

    def observe(self, timestamp: float, pose: np.ndarray, cov: np.ndarray | None = None) -> None:
        """Take this frame's estimate (and its covariance; None: exact): the twist follows the correction."""
        pred = self._prediction
        self._prediction = None
        self._last_t = float(timestamp)
        for learnt in (self._twist, self._calibration):  # the estimate is correlated only with what predicted it
            learnt.cross = np.zeros_like(learnt.cross)
        if pred is None or pred.timestamp != timestamp:
            return
        c = np.zeros((3, 3)) if cov is None else np.asarray(cov, dtype=np.float64)
        if pred.kind == Motion.ODOMETRY:
            self._calibration.follow(pred, pose, c)
            return
        self._twist.follow(pred, pose, c)
        self._updates += 1

    def widen(self, factor: float) -> None:
        """The last prediction was too confident by `factor` in variance (an innovation outlier): pose and
        twist alike, so that the twist follows the larger correction (entering a bend)."""
        if self._prediction is not None:
            pred = self._prediction
            self._prediction = replace(pred, joint=pred.joint * factor)

    def texture_step(
        self, bev_motion: BevMotion, views: Sequence[tuple[float, np.ndarray]], frame: FrameInput, degenerate: bool = False
    ) -> TextureStep | None:
        """The floor texture's step for `predict`, when this frame's prediction is constant velocity and either no
        twist has been corrected yet or the last frame left some direction of the pose to the prior (`degenerate`);
        else None. `views`: earlier frames' (timestamp, BEV), oldest first; the step is measured from the oldest
        one the twist says is still near enough (`BevMotion.baseline`), so that the same two pixels of error are
        a smaller error of the twist. Its heading change is searched within three sigma of the twist's turn over
        that interval. Where the markings leave the slide along a single arc free, the twist alone carried it:
        the unseen trefoil at 30 fps ran 2.2 degrees of heading off in a bend (98.1 % of its lap within 5 cm / 2
        degrees). Measured on every frame instead, the texture's speed lost laps (the rectangle at 10 fps: 100 ->
        92.5 %; its bends approached at a biased speed)."""
        kind = self.resolve(frame.odometry_step is not None)
        wanted = degenerate or not self.knows_velocity
        if kind != Motion.CONSTANT_VELOCITY or not wanted or not views or frame.features is None:
            return None
        v = self._twist.mean
        reach = bev_motion.baseline(float(np.hypot(v[0], v[1])), abs(float(v[2]))) if self.knows_velocity else 0.0
        then, before = next(((t, bev) for t, bev in views if frame.timestamp - t <= reach), views[-1])
        interval = frame.timestamp - then
        if interval <= 0:
            return None
        radius = 3.0 * float(np.sqrt(self._twist.cov[2, 2])) * interval
        step, _ = bev_motion.step(before, frame.features.bev, float(v[2]) * interval, radius)
        return TextureStep(step, bev_motion.step_covariance, interval)

    def predict(
        self,
        pose: np.ndarray,
        cov: np.ndarray,
        timestamp: float,
        odometry_step: np.ndarray | None,
        texture: TextureStep | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(predicted pose, covariance) at `timestamp` from the last estimate `pose` with covariance `cov`.
        `texture` (`texture_step`): at constant velocity, the floor's measurement of the twist, taken before
        predicting. The markings cannot measure it where they leave the slide along a single arc (heading and
        position together) to the twist's prior: without it a start in a bend kept a zero turn rate and its
        heading ran 0.8 degrees a frame off (trefoil, 30 fps)."""
        dt = timestamp - self._last_t if self._last_t is not None else 0.0
        kind = self.resolve(odometry_step is not None)
        if kind == Motion.ODOMETRY:
            require(odometry_step is not None, "localizer.motion", "odometry needs odometry.csv in the recording")
            assert odometry_step is not None
            pose, cov = np.asarray(pose, dtype=np.float64), np.asarray(cov, dtype=np.float64)
            return self._predict_odometry(pose, cov, timestamp, dt, odometry_step)
        if kind == Motion.NONE:
            zero = np.zeros(3)
            return propagate(pose, cov, zero, step_covariance(zero, dt, self.velocity_noise))
        if texture is not None:
            self._twist.measure(texture, texture.interval)
        return self._predict_velocity(np.asarray(pose, dtype=np.float64), np.asarray(cov, dtype=np.float64), timestamp, dt)

    def _predict_odometry(
        self, pose: np.ndarray, cov: np.ndarray, timestamp: float, dt: float, step: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The odometry step with its calibration taken out: the joint (pose, calibration) prediction."""
        cal = self._calibration
        bias, scale = cal.mean
        corrected = np.array([step[0] * (1.0 - scale), step[1] * (1.0 - scale), step[2] - bias * dt])
        noise = step_covariance(corrected, dt, self.odometry_noise)
        if not self._calibration_estimated:  # plain odometry
            return propagate(pose, cov, corrected, noise)
        f, g = composition_jacobians(pose, corrected)
        d_step = np.array([[0.0, -step[0]], [0.0, -step[1]], [-dt, 0.0]])  # d corrected / d (bias, scale)
        jac = np.block([[f, g @ d_step], [np.zeros((2, 3)), np.eye(2)]])
        joint = jac @ cal.joint(cov) @ jac.T
        joint[:3, :3] += g @ noise @ g.T
        predicted = compose(pose, corrected)
        self._prediction = _Prediction(float(timestamp), Motion.ODOMETRY, predicted, cal.mean.copy(), joint)
        return predicted, joint[:3, :3].copy()

    def _predict_velocity(self, pose: np.ndarray, cov: np.ndarray, timestamp: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Constant twist over `dt`: the joint (pose, twist) prediction of the Kalman filter."""
        n = self.velocity_noise
        twist = self._twist
        step = twist.mean * dt
        f, g = composition_jacobians(pose, step)
        jac = np.block([[f, g * dt], [np.zeros((3, 3)), np.eye(3)]])
        joint = twist.joint(cov)
        slip = step_covariance(step, dt, MotionNoise(n.trans_per_m, n.rot_per_rad, n.rot_per_m, 0.0, 0.0))
        walk = np.diag([n.trans_per_s**2, n.trans_per_s**2, n.rot_per_s**2]) * dt  # twist random walk
        noise = np.zeros((6, 6))
        noise[:3, :3] = g @ (slip + walk * dt**2 / 3.0) @ g.T
        noise[:3, 3:] = g @ walk * dt / 2.0
        noise[3:, :3] = noise[:3, 3:].T
        noise[3:, 3:] = walk
        joint = jac @ joint @ jac.T + noise
        predicted = compose(pose, step)
        self._prediction = _Prediction(float(timestamp), Motion.CONSTANT_VELOCITY, predicted, twist.mean.copy(), joint)
        return predicted, joint[:3, :3].copy()
