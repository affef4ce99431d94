"""The camera's pitch and roll per frame: the filter every method shares, and an estimator for methods
that do not register the mount jointly with the pose.

The mount wobbles about camera.yaml's calibration, so its prior is the last estimate plus a random
walk, pulled towards the calibration (`MountFilter`). The robust tracker frees the mount inside its own
registration; the paper's localizer (`extractor.mount=estimated`) and other methods use
`MountEstimator`: one likelihood-field registration from the prediction, with a pose prior weak enough
not to matter, frees only the mount directions the frame pins apart from the pose, and the points
are re-projected with the filtered estimate before the method's own registration.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lanebench.features.segment import grid_downsample
from lanebench.lanemap import LineClass
from lanebench.registration.field import FieldFit, FieldRegistration, ObservableMount, Prior


@dataclass
class MountFilter:
    """Pitch / roll offsets from camera.yaml (radians): mean and per-axis variance between frames."""

    sigma: float  # calibration spread (radians)
    rate: float  # how fast the mount may change (radians per second)
    mean: np.ndarray = field(init=False)
    var: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.mean = np.zeros(2)
        self.var = np.full(2, self.sigma**2)

    def prior(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(mean, variance) of this frame's mount: last estimate + random walk, pulled to the calibration."""
        var_walk = self.var + (self.rate * dt) ** 2
        var = 1.0 / (1.0 / var_walk + 1.0 / self.sigma**2)
        return var * self.mean / var_walk, var

    def update(self, prior_mean: np.ndarray, prior_var: np.ndarray, fit: FieldFit | None, seen: ObservableMount | None) -> None:
        """Take a fit's mount where the frame pinned it; directions it did not pin keep the prior's spread."""
        if fit is None or seen is None or not seen.any:
            self.mean, self.var = prior_mean.copy(), prior_var.copy()
            return
        held = np.eye(2) - seen.basis @ seen.basis.T
        self.mean, self.var = fit.mount, np.diag(fit.covariance[3:, 3:] + held @ np.diag(prior_var) @ held).copy()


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
        self.filter.update(mean, var, fit, seen)
        return self.field.mount.apply(points, self.filter.mean), self.filter.mean.copy()
