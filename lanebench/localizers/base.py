"""The protocol every localizer implements, and the per-frame record it returns.

A localizer owns its state (last pose, covariance, history), as KISS-ICP's pipeline does: the run
loop hands it one frame at a time and writes what comes back. A method's own numbers travel in the
record's `numbers` (per_frame.csv columns) and its drawable evidence in `view`, so that the run loop,
the experiments and the Rerun logging do not care which method runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from lanebench.features.onboard import OnboardFeatures


@dataclass(frozen=True)
class FrameInput:
    """What a localizer gets per frame: the onboard features and the odometry step since the last frame."""

    index: int
    timestamp: float
    features: OnboardFeatures | None  # None: the frame could not be read
    odometry_step: np.ndarray | None  # (dx, dy, dyaw) in the previous vehicle frame; None without odometry


@dataclass
class ViewData:
    """Drawable evidence of one frame for the viewer (world metres unless noted)."""

    source_vehicle: np.ndarray  # Nx2 points used, vehicle frame (after any mount correction)
    roi_world: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    roi_polygon: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    initial_guesses: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    particles: np.ndarray | None = None  # Px3 particle poses of a particle filter
    hypotheses: np.ndarray | None = None  # Hx3 poses a search keeps alive (global initialisation, recovery)
    hypothesis_weights: np.ndarray | None = None  # (H,) their probabilities


@dataclass
class Estimate:
    """One frame's result: pose, prediction, covariance, status and the evidence behind them."""

    frame: int
    pose: np.ndarray  # (3,) x, y, yaw
    predicted: np.ndarray  # (3,) the prediction this frame started from
    status: str
    covariance: np.ndarray | None  # 3x3 (x, y, yaw) or None when the method has none
    numbers: dict[str, Any]  # method-specific per_frame.csv columns
    view: ViewData
    register_time_s: float = 0.0


class Localizer(Protocol):
    """A localization method: started at a pose, then updated frame by frame."""

    name: str
    columns: tuple[str, ...]  # the keys of Estimate.numbers, in per_frame.csv order

    def start(self, pose: np.ndarray) -> None:
        """Reset the state to a first pose (before frame 0)."""
        ...

    def update(self, frame: FrameInput) -> Estimate:
        """Localize one frame."""
        ...

    def summary(self) -> dict[str, Any]:
        """Run-level facts of the method for metrics.json (e.g. what it measured on the map)."""
        ...


# per_frame.csv columns every registration-based method reports (its Estimate.numbers keys)
FIT_COLUMNS = ("nn_rmse_m", "inlier_rmse_m", "fitness", "iterations", "converged", "n_source", "n_skipped")
MOUNT_COLUMNS = ("pitch_offset_deg", "roll_offset_deg")  # the per-frame camera mount estimate, where a method makes one
CALIBRATION_COLUMNS = ("odom_yaw_bias", "odom_scale")  # the odometry's learnt yaw-rate bias (rad/s) and scale error

_COV_INDEX = {"xx": (0, 0), "xy": (0, 1), "xyaw": (0, 2), "yy": (1, 1), "yyaw": (1, 2), "yawyaw": (2, 2)}
COVARIANCE_COLUMNS = tuple(f"cov_{n}" for n in _COV_INDEX)


def covariance_columns(cov: np.ndarray | None) -> dict[str, float]:
    """The six distinct entries of a 3x3 pose covariance as per_frame.csv columns (NaN when absent)."""
    return {f"cov_{n}": float(cov[i, j]) if cov is not None else float("nan") for n, (i, j) in _COV_INDEX.items()}


def covariance_from_columns(table: Any) -> np.ndarray:
    """(N, 3, 3) covariances back from a per-frame table's cov_* columns."""
    out = np.empty((len(table), 3, 3))
    for n, (i, j) in _COV_INDEX.items():
        out[:, i, j] = out[:, j, i] = np.asarray(table[f"cov_{n}"], dtype=np.float64)
    return out
