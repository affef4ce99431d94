"""Several pose hypotheses tracked at once, until one explains the drive far better than all the others.

A lane map is ambiguous: a straight looks like every other straight, an arc like the rest of its arc,
the dashes repeat every period. So a global (or widened local) search returns many hypotheses, and each
is kept alive as a robust-tracker state: propagated with the same motion model (odometry, or constant
velocity seeded by the floor texture's motion), registered on the likelihood field under its own
motion prior, its points in unknown map regions skipped at its own pose. Its evidence is the frame's
negative log posterior (field cost + prior cost: the prior cost is what punishes a hypothesis whose
motion disagrees with its view) above the best hypothesis's, summed over frames, each scaled by the
share of the camera's view that is new since the last frame: consecutive frames see the same paint,
clutter and map defects again, so one view counts once, however many frames see it (the first frame
has already selected the hypotheses, within the search's margin). One frame alone can mislead by more
than the margin: a box or a worn dash in view can make a wrong pose fit better than the true one. A
hypothesis dies when its markings stop fitting (the health monitor's fit fraction) or when its summed
excess passes the search's margin: the log-odds of the innovation test's probability plus what a
quarter marking width of misplacement costs every point (closer than that, the map's paint cannot tell
two poses apart). Once the car has driven one view length since the search (the view has renewed), a
hypothesis dominates when it is the only one left. (A posterior-probability test at the innovation test's
0.999, a log-ratio of 6.9, is not enough: on the kidney, a mirrored pose in the other lane, driving the
other way, kept fitting about 6 units per view better than the truth and would have won.) Until then
the frame is `searching`, the reported pose is the most probable hypothesis and the covariance that of the whole
mixture (weights exp(-excess)).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from lanebench.geometry import transform_points, wrap_angle
from lanebench.localizers.base import Estimate, FrameInput, ViewData, covariance_columns
from lanebench.localizers.global_search import GlobalSearch, SearchWindow
from lanebench.localizers.motion import Motion, MotionModel, propagate
from lanebench.registration.field import FieldFit, FieldRegistration

if TYPE_CHECKING:
    from lanebench.localizers.robust import RobustLocalizer


@dataclass
class Track:
    """One hypothesis: a robust-tracker state with its accumulated log-weight."""

    pose: np.ndarray
    cov: np.ndarray
    cost: float  # this frame's negative log posterior
    motion: MotionModel
    fit: FieldFit
    excess: float = 0.0  # summed cost above the best hypothesis (the negative log-likelihood ratio)


@dataclass
class HypothesisSet:
    """The hypotheses of one search (global, or local in `window`), updated frame by frame."""

    loc: RobustLocalizer
    search: GlobalSearch
    window: SearchWindow | None = None  # None: the whole map
    tracks: list[Track] = field(default_factory=list)
    searches: int = 0
    driven: float = 0.0  # metres since the search (the hypotheses' median step)
    search_time_s: float = 0.0
    _previous_bev: np.ndarray | None = None

    @property
    def probability(self) -> float:
        return self.loc.probability

    @cached_property
    def field(self) -> FieldRegistration:
        """The tracker's field registration on the thinned cloud: every point is its own measurement."""
        f = self.loc.field
        return replace(f, settings=replace(f.settings, correlation=self.search.model.correlation))

    def _points(self, pts: np.ndarray, cls: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The frame's points minus those this pose puts in unknown map regions."""
        loc = self.loc
        if not (loc.settings.skip_unknown and loc.unknown is not None):
            return pts, cls
        out = loc.unknown.covers(transform_points(pose, pts))
        return pts[~out], cls[~out]

    def _fit(self, pts: np.ndarray, cls: np.ndarray, pose: np.ndarray, prior_cov: np.ndarray | None, dt: float) -> FieldFit:
        loc = self.loc
        p, c = self._points(pts, cls, pose)
        prior = loc.registration_prior(pose) if prior_cov is None else loc._prior(pose, prior_cov, dt)
        state = np.r_[pose, prior.mean[3:]]
        seen = loc.observable_mount(p, c, state) if loc.field.estimate_mount else None  # the mount belongs to the image
        free = seen is not None and seen.any
        return self.field.fit(p, c, state, prior, free_mount=free, observable=seen if free else None)

    def _start(self, pts: np.ndarray, cls: np.ndarray, timestamp: float) -> None:
        """Search this frame's thinned cloud, in the window (if any) and on the whole map, and seed the tracks.
        The window's hypotheses are searched apart so that the whole map's limit never crowds them out; the
        whole map is always searched too, since a window can hold a wrong pose that fits alone (a kidnap)."""
        loc = self.loc
        margin = self.search.margin(len(pts), self.probability)
        tracks = []
        for window in [self.window, None] if self.window is not None else [None]:
            t0 = time.perf_counter()
            hits = self.search.search(pts, cls, margin, loc.settings.max_hypotheses, window)
            self.search_time_s += time.perf_counter() - t0
            self.searches += 1
            for pose in hits.poses:
                fit = self._fit(pts, cls, pose, None, 0.0)
                if fit.inlier_fraction < loc.settings.min_fit_fraction:
                    continue
                motion = MotionModel(loc.motion.kind, loc.settings.odometry_noise, loc.settings.velocity_noise)
                motion.reset()
                motion.observe(timestamp, fit.pose, fit.covariance[:3, :3])
                tracks.append(Track(fit.pose, fit.covariance[:3, :3], fit.cost, motion, fit))
        self.window = None
        self.tracks = self._merge(tracks)

    def _merge(self, tracks: list[Track]) -> list[Track]:
        """Hypotheses that converged onto one another become one (the heavier survives)."""
        lever = self.loc.view_lever
        kept: list[Track] = []
        for t in sorted(tracks, key=lambda t: t.excess + t.cost):
            apart = [np.hypot(*(t.pose[:2] - k.pose[:2])) + lever * abs(float(wrap_angle(t.pose[2] - k.pose[2]))) for k in kept]
            if all(d >= self.search.separation for d in apart):
                kept.append(t)
        return kept

    def _predict(self, track: Track, frame: FrameInput, step_bev: np.ndarray | None, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """A track's prediction: its own motion model, or the floor texture's step before it knows its velocity."""
        loc = self.loc
        kind = track.motion.resolve(frame.odometry_step is not None)
        if kind == Motion.CONSTANT_VELOCITY and not track.motion.knows_velocity and step_bev is not None:
            sigma = 2.0 * loc.extractor.bev.spec.resolution  # as the tracker's own seed
            yaw_sd = loc.settings.velocity_noise.rot_per_s * dt
            return propagate(track.pose, track.cov, step_bev, np.diag([sigma**2, sigma**2, yaw_sd**2]))
        return track.motion.predict(track.pose, track.cov, frame.timestamp, frame.odometry_step)

    def update(self, frame: FrameInput, dt: float) -> tuple[Estimate, Track | None]:
        """(this frame's estimate, the dominant track once one dominates, else None)."""
        t0 = time.perf_counter()
        loc = self.loc
        feats = frame.features
        if feats is None:
            return self._report(frame, np.zeros((0, 2)), "unreadable", t0), None
        pts, cls = self.search.thin(*loc.measurement(feats, None)[:2])  # one point per marking width, as searched
        if len(pts) < loc.settings.min_source_points:
            self._previous_bev = feats.bev
            return self._report(frame, pts, "searching", t0), None
        spec = loc.extractor.bev.spec
        view = spec.x_max - spec.x_min
        if not self.tracks:
            self._start(pts, cls, frame.timestamp)
            self.driven = 0.0
        else:
            step_bev = None
            if self._previous_bev is not None and loc.motion.resolve(frame.odometry_step is not None) == Motion.CONSTANT_VELOCITY:
                step_bev, _ = loc.bev_motion.step(self._previous_bev, feats.bev, 0.0)
            alive, steps = [], []
            for t in self.tracks:
                predicted, cov_pred = self._predict(t, frame, step_bev, dt)
                fit = self._fit(pts, cls, predicted, cov_pred, dt)
                if fit.inlier_fraction < loc.settings.min_fit_fraction:
                    continue
                steps.append(float(np.hypot(*(fit.pose[:2] - t.pose[:2]))))
                share = min(1.0, steps[-1] / view)
                t.pose, t.cov, t.fit, t.cost = fit.pose, fit.covariance[:3, :3], fit, fit.cost
                t.excess += share * fit.cost  # the best's share is taken off below (only differences matter)
                t.motion.observe(frame.timestamp, fit.pose, fit.covariance[:3, :3])
                alive.append(t)
            self.tracks = self._merge(alive)
            self.driven += float(np.median(steps)) if steps else 0.0
        self._previous_bev = feats.bev
        if not self.tracks:  # nothing fits: search the whole map again on the next frame
            self.window = None
            return self._report(frame, pts, "searching", t0), None
        margin = self.search.margin(len(pts), self.probability)
        least = min(t.excess for t in self.tracks)
        for t in self.tracks:
            t.excess -= least
        self.tracks = [t for t in self.tracks if t.excess <= margin]
        if self.driven >= view and len(self.tracks) == 1:
            return self._report(frame, pts, "resolved", t0), self.tracks[0]
        return self._report(frame, pts, "searching", t0), None

    def _weights(self) -> np.ndarray:
        excess = np.array([t.excess for t in self.tracks])
        w = np.exp(excess.min() - excess)
        return w / w.sum()

    def _report(self, frame: FrameInput, pts: np.ndarray, status: str, t0: float) -> Estimate:
        """The frame's estimate while searching: the most probable hypothesis and the mixture's covariance."""
        loc = self.loc
        if not self.tracks:
            pose, cov = loc._pose.copy(), None
            poses, weights = np.zeros((0, 3)), np.zeros(0)
            fit = None
        else:
            weights = self._weights()
            poses = np.array([t.pose for t in self.tracks])
            best = self.tracks[int(np.argmax(weights))]
            pose, fit = best.pose.copy(), best.fit
            d = poses - pose
            d[:, 2] = wrap_angle(d[:, 2])
            cov = sum(w * (t.cov + np.outer(e, e)) for w, t, e in zip(weights, self.tracks, d, strict=True))
        numbers = {
            "n_source": len(pts),
            "n_hypotheses": len(self.tracks),
            "best_probability": float(weights.max()) if len(weights) else float("nan"),
            **covariance_columns(cov),
        }
        if fit is not None:
            numbers.update(
                {
                    "nn_rmse_m": fit.rms,
                    "inlier_rmse_m": fit.rms,
                    "fitness": fit.inlier_fraction,
                    "iterations": fit.iterations,
                    "pitch_offset_deg": float(np.degrees(fit.mount[0])),
                    "roll_offset_deg": float(np.degrees(fit.mount[1])),
                }
            )
        view = ViewData(
            pts if fit is None else loc.field.mount.apply(pts, fit.mount), hypotheses=poses, hypothesis_weights=weights
        )
        return Estimate(frame.index, pose, pose.copy(), status, cov, numbers, view, time.perf_counter() - t0)
