"""The paper's localizer: ROI crop, K initial poses, ICP from each, lowest NN RMSE, propagation.

Faithful default: the next frame's predicted pose is this frame's result (no motion model);
`motion="odometry"` composes the odometry increment onto it instead. A frame with too few
lane or map points, or whose best ICP is not usable, keeps the prediction and is flagged.
Onboard points that the prediction places in map regions with no information (suppressed
glare) are left out of registration and scoring when `skip_unknown` is on. With
`extractor.mount=estimated` (not the paper's) each frame is first re-projected with its own
camera pitch and roll (localizers/mount.py).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lanebench.errors import require
from lanebench.features.aerial import UnknownRegions
from lanebench.geometry import compose, transform_points
from lanebench.localizers.base import FIT_COLUMNS, MOUNT_COLUMNS, Estimate, FrameInput, ViewData
from lanebench.localizers.mount import MountEstimator
from lanebench.point_grid import PointGrid
from lanebench.registration import Registration, RegistrationResult


@dataclass(frozen=True)
class LocalizerSettings:
    """Knobs of the paper's method (sizes in metres, angles in degrees)."""

    roi_length: float = 4.0  # along the predicted heading
    roi_width: float = 4.0  # across it
    roi_forward_offset: float = 0.0  # ROI centre ahead of the vehicle origin
    n_initial: int = 9
    spread_xy: float = 0.05  # < half a dash period
    spread_yaw_deg: float = 5.0
    pattern: str = "lattice"  # 'lattice' (deterministic) or 'random' (seeded)
    seed: int = 0
    min_source_points: int = 30
    min_roi_points: int = 50
    max_nn_rmse: float = 0.25  # a best candidate worse than this is not trusted (metres)
    motion: str = "none"  # 'none' (paper) or 'odometry'
    skip_unknown: bool = True  # drop onboard points that land in suppressed (glare) map regions

    def validate(self) -> None:
        require(
            self.roi_length > 0 and self.roi_width > 0,
            "localizer.roi",
            f"size must be > 0, got {self.roi_length} x {self.roi_width}",
        )
        require(self.n_initial >= 1, "localizer.n_initial", f"must be >= 1, got {self.n_initial}")
        require(self.spread_xy >= 0 and self.spread_yaw_deg >= 0, "localizer.spread", "spreads must be >= 0")
        require(
            self.pattern in ("lattice", "random"), "localizer.pattern", f"must be 'lattice' or 'random', got {self.pattern!r}"
        )
        require(self.motion in ("none", "odometry"), "localizer.motion", f"must be 'none' or 'odometry', got {self.motion!r}")
        require(self.min_source_points >= 3, "localizer.min_source_points", "must be >= 3")
        require(self.max_nn_rmse > 0, "localizer.max_nn_rmse", "must be > 0")


@dataclass
class FrameEstimate:
    """What the localizer decided for one frame, with the evidence it used."""

    frame: int
    pose: np.ndarray
    predicted: np.ndarray
    status: str  # 'ok', 'few_source_points', 'few_map_points', 'bad_fit'
    best: RegistrationResult | None
    candidates: list[RegistrationResult]
    initial_guesses: np.ndarray
    roi_points: np.ndarray
    roi_polygon: np.ndarray
    n_source: int
    n_skipped: int
    register_time_s: float

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def initial_offsets(n: int, spread_xy: float, spread_yaw: float, pattern: str, seed: int) -> np.ndarray:
    """Kx3 offsets (forward, left, yaw) around a prediction; the first is always zero."""
    if pattern == "random":
        rng = np.random.default_rng(seed)
        off = rng.uniform(-1.0, 1.0, (n, 3))
        off[0] = 0.0
    else:
        levels = 1
        while levels**3 < n:
            levels += 2
        axis = np.linspace(-1.0, 1.0, levels) if levels > 1 else np.zeros(1)
        grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
        order = np.lexsort((grid[:, 0], grid[:, 1], grid[:, 2], np.round(np.linalg.norm(grid, axis=1), 9)))
        off = grid[order[:n]]
    return off * np.array([spread_xy, spread_xy, spread_yaw])


@dataclass
class PaperLocalizer:
    """Frame-by-frame localization against a fixed map cloud with one registration backend."""

    map_cloud: np.ndarray
    backend: Registration
    settings: LocalizerSettings = field(default_factory=LocalizerSettings)
    unknown: UnknownRegions | None = None
    offsets: np.ndarray | None = None  # explicit Kx3 initial-pose offsets; None = the settings' pattern
    mount: MountEstimator | None = None  # extractor.mount=estimated: re-project each frame with its own pitch / roll
    name: str = "paper"
    columns: tuple[str, ...] = (*FIT_COLUMNS, "n_roi")

    def __post_init__(self) -> None:
        self.settings.validate()
        if self.mount is not None:
            self.columns = (*self.columns, *MOUNT_COLUMNS)
        s = self.settings
        if self.offsets is None:
            self.offsets = initial_offsets(s.n_initial, s.spread_xy, np.radians(s.spread_yaw_deg), s.pattern, s.seed)
        self.offsets = np.asarray(self.offsets, dtype=np.float64).reshape(-1, 3)
        self._grid = PointGrid(self.map_cloud, max(s.roi_length, s.roi_width) / 4)  # the crop looks at a few dozen cells
        self.backend.set_map(self.map_cloud)  # every ROI is a crop of the map: its nearest table is built once
        self.start(np.zeros(3))

    def start(self, pose: np.ndarray) -> None:
        """First frame starts from `pose` (the paper: a known initial pose)."""
        self._pose = np.asarray(pose, dtype=np.float64).copy()
        self._first = True
        if self.mount is not None:
            self.mount.reset()

    def update(self, frame: FrameInput) -> Estimate:
        """Predict (previous result, plus odometry if enabled), then localize this frame from there."""
        predicted = self._pose.copy() if self._first else self.predict(self._pose, frame.odometry_step)
        self._first = False
        if frame.features is None:
            return Estimate(frame.index, predicted.copy(), predicted, "unreadable", None, {}, ViewData(np.zeros((0, 2))))
        points, offsets = frame.features.points, None
        if self.mount is not None:
            points, offsets = self.mount.correct(points, predicted, frame.timestamp)
        est = self.step(frame.index, points, predicted)
        self._pose = est.pose
        best = est.best
        numbers = {
            "nn_rmse_m": best.nn_rmse if best else np.nan,
            "inlier_rmse_m": best.inlier_rmse if best else np.nan,
            "fitness": best.fitness if best else np.nan,
            "iterations": best.iterations if best else 0,
            "converged": best.converged if best else False,
            "n_source": est.n_source,
            "n_skipped": est.n_skipped,
            "n_roi": len(est.roi_points),
        }
        if offsets is not None:
            numbers.update(dict(zip(MOUNT_COLUMNS, np.degrees(offsets).tolist(), strict=True)))
        view = ViewData(points, est.roi_points, est.roi_polygon, est.initial_guesses)
        return Estimate(est.frame, est.pose, predicted, est.status, None, numbers, view, est.register_time_s)

    def summary(self) -> dict[str, Any]:
        return {"motion": self.settings.motion}

    def initial_guesses(self, predicted: np.ndarray) -> np.ndarray:
        """The K world poses ICP starts from, laid out in the predicted pose's own frame."""
        return np.array([compose(predicted, o) for o in self.offsets])

    def roi(self, predicted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map points inside the heading-oriented ROI rectangle, and its 4 world corners."""
        s = self.settings
        centre = compose(predicted, np.array([s.roi_forward_offset, 0.0, 0.0]))
        hl, hw = s.roi_length / 2, s.roi_width / 2
        corners = transform_points(centre, np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]]))
        return self.map_cloud[self._grid.in_rectangle(centre, hl, hw)], corners

    def predict(self, previous: np.ndarray, odometry_step: np.ndarray | None) -> np.ndarray:
        """Next frame's prediction: the previous result, plus the odometry step if enabled."""
        if self.settings.motion == "odometry" and odometry_step is not None:
            return compose(previous, odometry_step)
        return np.asarray(previous, dtype=np.float64).copy()

    def step(self, frame: int, source: np.ndarray, predicted: np.ndarray) -> FrameEstimate:
        """Localize one frame's Nx2 vehicle-frame lane cloud from the predicted pose."""
        s = self.settings
        guesses = self.initial_guesses(predicted)
        roi_points, polygon = self.roi(predicted)
        n_all = len(source)
        if s.skip_unknown and self.unknown is not None and n_all:
            source = source[~self.unknown.covers(transform_points(predicted, source))]
        skipped = n_all - len(source)

        def keep(status: str, candidates: list[RegistrationResult], best: RegistrationResult | None, dt: float) -> FrameEstimate:
            return FrameEstimate(
                frame,
                predicted.copy(),
                predicted,
                status,
                best,
                candidates,
                guesses,
                roi_points,
                polygon,
                len(source),
                skipped,
                dt,
            )

        if len(source) < s.min_source_points:
            return keep("few_source_points", [], None, 0.0)
        if len(roi_points) < s.min_roi_points:
            return keep("few_map_points", [], None, 0.0)
        t0 = time.perf_counter()
        self.backend.set_target(roi_points)
        candidates = self.backend.register(source, guesses)
        dt = time.perf_counter() - t0
        best = min(candidates, key=lambda r: r.nn_rmse)
        if not np.isfinite(best.nn_rmse) or not np.all(np.isfinite(best.pose)) or best.nn_rmse > s.max_nn_rmse:
            return keep("bad_fit", candidates, best, dt)
        return FrameEstimate(
            frame, best.pose, predicted, "ok", best, candidates, guesses, roi_points, polygon, len(source), skipped, dt
        )
