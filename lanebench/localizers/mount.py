"""The camera's pitch and roll per frame: the filter every method shares, and an estimator for methods
that do not register the mount jointly with the pose.

The mount wobbles about camera.yaml's calibration, so its prior is the last estimate plus a random
walk, pulled towards the calibration by the spread the filter has measured (`MountFilter`). The robust
tracker frees the mount inside its own registration, in every direction, under that prior; the paper's
localizer (`extractor.mount=estimated`) and other methods use `MountEstimator`: one likelihood-field
registration from the prediction, with a pose prior weak enough not to matter, frees only the mount
directions the frame pins apart from the pose, and the points are re-projected with the filtered
estimate before the method's own registration.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lanebench.features.segment import grid_downsample
from lanebench.lanemap import LineClass
from lanebench.registration.field import FieldFit, FieldRegistration, ObservableMount, Prior


def _measured_scale(first_guess: float, weight_s: float, samples: np.ndarray, sample_s: float) -> np.ndarray:
    """(2,) a spread measured from per-axis samples (rows; nan where an axis had none; `sample_s` seconds
    apart), averaged in log with `first_guess` weighing `weight_s` seconds. The median of squares (0.455
    variance for a Gaussian) keeps a few biased readings from widening it; the readings' own noise stays in
    (their stated variance is conservative: pixels of one marking are correlated), so the spread errs wide."""
    n = np.sum(np.isfinite(samples), axis=0)
    if len(samples) == 0 or not n.any():
        return np.full(2, first_guess)
    var = np.array(
        [np.median(c[np.isfinite(c)] ** 2) / 0.4549 if k else first_guess**2 for c, k in zip(samples.T, n, strict=True)]
    )
    var = np.maximum(var, (0.01 * first_guess) ** 2)
    weight = n * sample_s  # seconds of samples per axis
    log_var = (weight_s * np.log(first_guess**2) + weight * np.log(var)) / (weight_s + weight)
    return np.sqrt(np.exp(log_var))


@dataclass
class MountFilter:
    """Pitch / roll offsets from camera.yaml (radians): mean and per-axis variance between frames.

    How far the mount strays from the calibration (`spread`) and how fast it moves (`walk`) are measured,
    not assumed: the configured `sigma` and `rate` are first guesses worth `prior_s` seconds of frames,
    and every frame that pins the mount by itself adds its own reading of the offset. Over each axis's last
    `horizon_s` seconds of readings, their robust second moment is the spread and that of their
    frame-to-frame change the rate. A camera that does not wobble ends with a tight prior, so that a frame
    which cannot tell the mount from the pose (a bend) cannot trade one for the other; one that wobbles
    keeps a prior as wide and as quick as its wobble."""

    sigma: float  # first guess of the calibration spread (radians)
    rate: float  # first guess of how fast the mount changes (radians per second)
    prior_s: float = 1.0  # seconds of frames the first guesses weigh
    horizon_s: float = 10.0  # seconds of readings remembered
    mean: np.ndarray = field(init=False)
    var: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.mean = np.zeros(2)
        self.var = np.full(2, self.sigma**2)
        self._times = np.zeros(0)  # the readings' times (seconds of frames) ...
        self._readings = np.zeros((0, 2))  # ... and (pitch, roll) readings: nan where not pinned
        self._time = 0.0
        self._dt = 0.0

    def _scales(self) -> tuple[np.ndarray, np.ndarray]:
        """(spread, walk) measured from the horizon's readings (one pass over them)."""
        t, z = self._times, self._readings
        sample_s = float(np.mean(np.diff(t))) if len(t) > 1 else 0.0  # mean seconds between the readings' frames
        spread = _measured_scale(self.sigma, self.prior_s, z, sample_s)
        walk = _measured_scale(self.rate, self.prior_s, np.diff(z, axis=0) / np.diff(t)[:, None], sample_s)
        return spread, walk

    @property
    def spread(self) -> np.ndarray:
        """(2,) measured std of the pitch and roll offsets about the calibration (radians)."""
        return self._scales()[0]

    @property
    def walk(self) -> np.ndarray:
        """(2,) measured std of the pitch and roll rates (radians per second), from consecutive readings."""
        return self._scales()[1]

    @property
    def measured(self) -> np.ndarray:
        """(2,) bool: the axes with a reading of their own within the horizon (their spread is measured, not guessed)."""
        return np.isfinite(self._readings).any(axis=0)

    def freed(self, pinned: ObservableMount) -> ObservableMount:
        """The mount directions a registration frees under this filter's prior: those the frame pins by itself
        (`pinned`) and every axis whose wobble the filter has measured. An axis never read is held at the prior's
        mean: under the first guess's 2 degree spread, a single arc (which cannot tell the mount from the pose)
        let the data's small biases slide the pose and mount along its flat valley, 16 degrees of pitch and 14 of
        heading at a better cost than the truth's; a tracker started there ran to 7 degrees of pitch and 6 of heading."""
        m = self.measured
        if m.all():
            return ObservableMount.every(pinned.jacobian)
        u, sv, _ = np.linalg.svd(np.column_stack([pinned.basis, np.eye(2)[:, m]]), full_matrices=False)
        return ObservableMount(pinned.jacobian, u[:, sv > 1e-9])

    def free_directions(
        self, field: FieldRegistration, points: np.ndarray, classes: np.ndarray, state: np.ndarray, pose_information: np.ndarray
    ) -> ObservableMount | None:
        """The mount directions a registration from `state` frees (None: no points): every one once both axes are
        measured, else `freed` of what the cloud pins apart from the pose (under `pose_information`), tested only
        then (it costs a residual evaluation with the mount's derivative)."""
        if len(points) == 0:
            return None
        if self.measured.all():
            return ObservableMount.every(field.mount.jacobian(points, state[3:])[1])
        pinned = field.observable_mount(points, classes, state, pose_information)
        return None if pinned is None else self.freed(pinned)

    def prior(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(mean, variance) of this frame's mount: last estimate + random walk, pulled to the calibration."""
        self._dt = dt
        spread, walk = self._scales()
        var_walk = self.var + (walk * dt) ** 2
        var = 1.0 / (1.0 / var_walk + 1.0 / spread**2)
        return var * self.mean / var_walk, var

    def update(
        self,
        prior_mean: np.ndarray,
        prior_var: np.ndarray,
        fit: FieldFit | None,
        seen: ObservableMount | None,
        pinned: ObservableMount | None = None,
    ) -> None:
        """Carry a fit's mount (freed in the directions `seen`) in the directions the frame pinned by itself
        (`pinned`; None: `seen`); the others keep the prior's mean and spread, and the measured spread learns
        from the pinned ones only. Where the frame cannot tell the mount from the pose (a single arc), the fit's
        mount is the prior's and the data's small biases, not a measurement of the wobble: carried from frame to
        frame, those biases added up along the arc's flat valley (a start in a trefoil bend: pitch 3 degrees,
        roll 1.8, heading 4.9 off within 36 frames, its odometry holding the turn)."""
        take = seen if pinned is None or seen is None else pinned
        if fit is None or seen is None or not seen.any or not take.any:
            self.mean, self.var = prior_mean.copy(), prior_var.copy()
        else:
            kept = take.basis @ take.basis.T
            held = np.eye(2) - kept
            self.mean = prior_mean + kept @ (fit.mount - prior_mean)
            self.var = np.diag(kept @ fit.covariance[3:, 3:] @ kept + held @ np.diag(prior_var) @ held).copy()
        self._time += self._dt
        if fit is not None and pinned is not None and pinned.any:
            self._learn(prior_mean, prior_var, fit, np.sum(pinned.basis**2, axis=1))

    def update_from(
        self, prior: Prior, fit: FieldFit | None, seen: ObservableMount | None, pinned: ObservableMount | None
    ) -> None:
        """`update` with the mount part of the registration's `prior` (mean, and variance from its information)."""
        self.update(prior.mean[3:], 1.0 / np.diag(prior.information)[3:], fit, seen, pinned)

    def _learn(self, prior_mean: np.ndarray, prior_var: np.ndarray, fit: FieldFit, pinned: np.ndarray) -> None:
        """Add a frame's reading of the mount: the fit's posterior with the mount prior taken out (information
        subtracted) is the frame's own reading (`pinned`: per axis, whether the frame pinned it alone)."""
        post_var = np.diag(fit.covariance[3:, 3:])
        info = 1.0 / np.maximum(post_var, 1e-300) - 1.0 / prior_var
        ok = (info > 0) & (pinned > 0.5)
        r = 1.0 / np.where(ok, info, 1.0)
        z = r * (fit.mount / np.maximum(post_var, 1e-300) - prior_mean / prior_var)
        self._times = np.append(self._times, self._time)
        self._readings = np.vstack([self._readings, np.where(ok, z, np.nan)])
        self._forget()

    def _forget(self) -> None:
        """Drop each axis's readings older than `horizon_s` before that axis's newest one, and rows left empty.
        Per axis and from its own newest reading, because frames that do not pin an axis say nothing of its
        wobble: timed from now, a minute of frames pinning only the roll (Duckietown's single oblique line)
        had aged the pitch's readings out, the pitch prior fell back to its 2 degree / 10 degree-per-second
        first guess, and the pitch ran to 5 degrees with the heading 4 degrees off."""
        t, z = self._times, self._readings
        newest = np.array([t[np.isfinite(c)].max() if np.isfinite(c).any() else -np.inf for c in z.T])
        z = np.where(t[:, None] < newest - self.horizon_s, np.nan, z)
        kept = np.isfinite(z).any(axis=1)
        self._times, self._readings = t[kept], z[kept]


@dataclass
class MountEstimator:
    """Per-frame mount from the map for a method that registers the pose on its own (e.g. the paper's ICP)."""

    field: FieldRegistration
    filter: MountFilter
    weak_pose_information: np.ndarray  # (3, 3): a pose prior that never matters where the markings speak
    cell: float  # metres: the points are thinned to one per cell for the estimate
    _last_t: float | None = None

    def reset(self) -> None:
        self.filter.reset()
        self._last_t = None

    def correct(self, points: np.ndarray, predicted: np.ndarray, timestamp: float) -> tuple[np.ndarray, np.ndarray]:
        """(points re-projected with this frame's mount estimate, the (pitch, roll) offsets in radians)."""
        dt = 0.0 if self._last_t is None else timestamp - self._last_t
        self._last_t = timestamp
        mean, var = self.filter.prior(dt)
        few, _ = grid_downsample(points, np.zeros(len(points)), self.cell)
        cls = np.full(len(few), LineClass.UNKNOWN, np.int8)
        state = np.r_[predicted, mean]
        seen = self.field.observable_mount(few, cls, state, self.weak_pose_information)
        fit = None
        if seen is not None and seen.any:
            prior = Prior.of(state, self.weak_pose_information, var)
            fit = self.field.fit(few, cls, state, prior, free_mount=True, observable=seen)
        self.filter.update(mean, var, fit, seen, seen)
        return self.field.mount.apply(points, self.filter.mean), self.filter.mean.copy()
