"""Several pose hypotheses tracked at once, until the drive leaves only one that explains the view.

A lane map is ambiguous: a straight looks like every other straight, an arc like the rest of its arc,
the dashes repeat every period. So a global (or widened local) search returns many hypotheses, and each
is kept alive as a robust-tracker state of its own: its own motion model (odometry, or constant velocity
seeded by the floor texture's motion) and its own camera pitch / roll filter (the mount a view shows
depends on where the hypothesis puts it; one shared, never-updated filter let a correct hypothesis drift
5 cm in 15 frames), registered on the tracker's likelihood field under its own motion prior, its points in
unknown map regions skipped at its own pose. Its evidence is the frame's negative log posterior (field
cost + prior cost: the prior cost is what punishes a hypothesis whose motion disagrees with its view),
computed for every hypothesis on the same points: those that no hypothesis puts in an unknown region (a
pose that hides its misfits in glare otherwise looks better than the truth), plus the negative information of
the map paint in its view that the camera left empty (`expected`). Per frame each hypothesis
keeps its cost above the frame's best. A hypothesis dies when its markings stop fitting (the health
monitor's fit fraction) or when its cost above the leader, averaged over the last WINDOW frames (the
current view: consecutive frames see the same paint, so they are not independent evidence, and frames
added do not make a ghost less likely), passes the margin: the innovation test's normal quantile times
the measured frame-to-frame noise of such a difference, and at least the log-odds of the innovation
test's probability (two exact ghosts differ by little, with little noise) and the cost of one dash missing
from the map (a map defect can favour a ghost by that much). When one hypothesis is left,
it wins. Until then the frame is `searching`, the reported pose is the most probable hypothesis and the
covariance that of the whole mixture (weights exp(-excess)).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
from scipy.stats import norm

from lanebench.features.bev_motion import VIEWS_KEPT
from lanebench.features.segment import grid_downsample
from lanebench.geometry import rms_distance, transform_points, wrap_angle
from lanebench.localizers.base import Estimate, FrameInput, ViewData, covariance_columns
from lanebench.localizers.expected import DetectionRate, ViewGrid, cells_covered
from lanebench.localizers.global_search import GlobalSearch, SearchWindow
from lanebench.localizers.motion import MotionModel, TextureStep
from lanebench.localizers.mount import MountFilter
from lanebench.registration.field import FieldFit, FieldRegistration, ObservableMount, Prior

if TYPE_CHECKING:
    from lanebench.localizers.robust import RobustLocalizer

# Frames whose evidence is averaged (the current view), and the fewest before any hypothesis is pruned: two
# frame-to-frame steps per rival to measure the noise by, and the first frame alone only selected the hypotheses
WINDOW = 3
MAD_TO_STD = 1.4826  # a normal's standard deviation per median absolute deviation


@dataclass
class Track:
    """One hypothesis: a robust-tracker state with the history of its evidence against the others."""

    pose: np.ndarray
    cov: np.ndarray
    cost: float  # this frame's negative log posterior, on the points no hypothesis puts in an unknown region
    motion: MotionModel
    mount: MountFilter  # its own camera pitch / roll filter: the mount it sees depends on where it puts the points
    fit: FieldFit
    above: list[float] = field(default_factory=list)  # per frame since the search: cost above that frame's best

    @property
    def excess(self) -> float:
        """Mean cost above the frame's best over the last WINDOW frames: the log-likelihood ratio of the current view."""
        return float(np.mean(self.above[-WINDOW:])) if self.above else 0.0


@dataclass(frozen=True)
class Fit:
    """One hypothesis's registration on a frame: the fit, the points it used, its prior cost."""

    fit: FieldFit
    known: np.ndarray  # (N,) bool: the frame's points this pose does not put in unknown map regions
    prior: Prior
    seen: ObservableMount | None  # the mount directions freed in the fit

    @property
    def prior_cost(self) -> float:
        dz = self.fit.state - self.prior.mean
        dz[2] = float(wrap_angle(dz[2]))
        return 0.5 * float(dz @ self.prior.information @ dz)


@dataclass
class HypothesisSet:
    """The hypotheses of one search (global, or local in `window`), updated frame by frame."""

    loc: RobustLocalizer
    search: GlobalSearch
    window: SearchWindow | None = None  # None: the whole map
    tracks: list[Track] = field(default_factory=list)
    searches: int = 0
    search_time_s: float = 0.0
    rate: DetectionRate = field(default_factory=DetectionRate)  # the camera's detection of map paint, measured
    _views: deque[tuple[float, np.ndarray]] = field(default_factory=lambda: deque(maxlen=VIEWS_KEPT))  # earlier BEVs

    @property
    def probability(self) -> float:
        return self.loc.probability

    @property
    def field(self) -> FieldRegistration:
        """The tracker's own field registration: every hypothesis registers the cloud the tracker would."""
        return self.loc.field

    @cached_property
    def defect_cost(self) -> float:
        """What one dash of paint missing from the map (worn, lost to glare or to the map's cleaning) costs a
        true pose: its points, all outliers. A rival that fits better by less may owe it to such a defect (a
        ghost one straight's dash-run away fit 10 units better than the truth, 5 % more of its points inliers)."""
        st = self.loc.lanemap.stats
        length = st.dash_length if st.dash_length is not None else self.loc.lane_width
        n = round(length * st.marking_width / self.loc.cell**2)
        return self.field.cost(np.zeros(n), np.zeros(n, bool))

    @cached_property
    def view_grid(self) -> ViewGrid:
        """The camera's visible ground in cells of half the gate: a map marking counts as seen when a camera point
        lies within one cell of it (about the gate, as far as the field pairs a point with its marking)."""
        return ViewGrid.of(self.loc.extractor.bev.spec, self.loc.extractor.roi, 0.5 * self.field.settings.gate)

    @cached_property
    def dash_cells(self) -> int:
        """Grid cells one dash (or, without dashes, one lane width) of paint can cover: what a dash the camera
        cannot see leaves empty."""
        st = self.loc.lanemap.stats
        length = st.dash_length if st.dash_length is not None else self.loc.lane_width
        return cells_covered(length, st.marking_width, self.view_grid.cell, self.loc.cell)

    @cached_property
    def map_cloud(self) -> tuple[np.ndarray, np.ndarray]:
        """The map's own marking points and classes (world), thinned as the tracker thins its cloud."""
        lm = self.loc.lanemap
        rows, cols = np.nonzero(lm.classes >= 0)
        return grid_downsample(lm.info.pixel_to_world(cols, rows), lm.classes[rows, cols], self.loc.cell)

    def _view(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The map's marking points the camera would see from `pose`, in the vehicle frame, with their classes."""
        spec = self.loc.extractor.bev.spec
        world, cls = self.map_cloud
        c, s = np.cos(pose[2]), np.sin(pose[2])
        local = (world - pose[:2]) @ np.array([[c, -s], [s, c]])
        inside = (local[:, 0] >= spec.x_min) & (local[:, 0] <= spec.x_max)
        inside &= (local[:, 1] >= spec.y_min) & (local[:, 1] <= spec.y_max)
        return local[inside], cls[inside]

    def tells_apart(self, a: np.ndarray, b: np.ndarray, margin: float) -> bool:
        """Whether the map itself tells poses `a` and `b` apart over the camera's view: each pose's own paint, put
        at the other, costs more than `margin` there. Where one view's paint fits at the other (the rectangle
        turned by 180 degrees, a dash-run along a straight), a difference in the camera's evidence can come from
        noise or from paint missing in the map at the truth (the field scores camera points only, so a pose whose
        map holds more paint is favoured: a mirror fit 16 units better than the truth), so it decides nothing."""
        for src, dst in ((a, b), (b, a)):
            pts, cls = self._view(src)
            keep = self._known(pts, dst)
            pts, cls = pts[keep], cls[keep]
            e, inlier, _ = self.field.residuals(pts, cls, np.r_[dst, 0.0, 0.0], jacobian=False)
            e0, inlier0, _ = self.field.residuals(pts, cls, np.r_[src, 0.0, 0.0], jacobian=False)
            if self.field.cost(e, inlier) - self.field.cost(e0, inlier0) <= margin:
                return False
        return True

    def _known(self, pts: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """Mask of the frame's points this pose does not put in unknown map regions."""
        loc = self.loc
        if not (loc.settings.skip_unknown and loc.unknown is not None):
            return np.ones(len(pts), bool)
        return ~loc.unknown.covers(transform_points(pose, pts))

    def _fit(
        self,
        pts: np.ndarray,
        cls: np.ndarray,
        pose: np.ndarray,
        prior_cov: np.ndarray | None,
        dt: float,
        mount: MountFilter | None = None,
        start: np.ndarray | None = None,
    ) -> Fit:
        """The registration from `start` (default `pose`) under the prediction `pose`, `prior_cov` and the
        hypothesis's `mount` (or, with None, registration alone) on the points `pose` does not put in unknown
        map regions."""
        loc = self.loc
        known = self._known(pts, pose)
        p, c = pts[known], cls[known]
        prior = loc.registration_prior(pose) if prior_cov is None else loc._prior(pose, prior_cov, dt, mount)
        state = np.r_[pose if start is None else start, prior.mean[3:]]
        seen = loc.observable_mount(p, c, state, mount) if loc.field.estimate_mount else None  # the mount belongs to the image
        free = seen is not None and seen.any
        obs = seen if free else None
        if prior_cov is None or not (loc.settings.fusion and loc.settings.remap) or not len(p):
            fit = self.field.fit(p, c, state, prior, free_mount=free, observable=obs)
        else:
            fit = self.field.fit_remapped(p, c, state, prior, rms_distance(p), free_mount=free, observable=obs)[0]
        return Fit(fit, known, prior, seen)

    def _update_mount(self, f: Fit, mount: MountFilter, pts: np.ndarray, cls: np.ndarray) -> None:
        """Carry a kept fit's pitch / roll into its hypothesis's mount filter, which learns the wobble's spread
        from the directions the fit's points pin apart from the pose, as the tracker's does: at the first guess's
        spread (2 degrees) a true hypothesis's pitch ran to 3.9 degrees through a bend at constant velocity, its
        heading with it."""
        pinned = None
        if f.seen is not None and f.seen.any:
            p, c = pts[f.known], cls[f.known]
            pinned = self.field.observable_mount(p, c, f.fit.state, self.loc._weak_pose_information())
        mount.update_from(f.prior, f.fit, f.seen, pinned)

    def _score(self, fits: list[Fit], pts: np.ndarray, cls: np.ndarray) -> list[float]:
        """Each fit's negative log posterior on the same points: those no hypothesis puts in an unknown map region
        (the search counts such points as fitting, so it picks poses that hide their misfits in glare; skipped
        in one hypothesis's cost only, they made such a pose look better than the truth), plus the negative
        information of the map paint in its view that the camera did not see (`expected`: the field alone favoured
        poses whose map holds more paint in view, 5 m away, 20-25 of their 80 paint cells empty in the camera)."""
        common = np.logical_and.reduce([f.known for f in fits])
        p, c = pts[common], cls[common]
        costs = [self.field.cost(*self.field.residuals(p, c, f.fit.state, jacobian=False)[:2]) + f.prior_cost for f in fits]
        return [a + b for a, b in zip(costs, self._missed(fits, pts, costs), strict=True)]

    def _missed(self, fits: list[Fit], pts: np.ndarray, costs: list[float]) -> list[float]:
        """Each fit's cost of the map paint in view the camera left empty beyond the cells one dash covers, at the
        detection rate measured so far, on this frame at the pose the camera's points fit best (`costs`; the most
        paint explained would pick a pose whose view holds little paint: 0.999, where the true pose misses 5 % of
        its paint cells). One dash the camera cannot see (worn, hidden, at the view's edge) is free, as the margin
        forgives one dash missing from the map: a true pose on the kidney missed 10 cells of a hidden dash, and
        3-10 cells are missed at every pose of the synthetic world, noise that only slowed the pruning."""
        grid, unknown = self.view_grid, self.loc.unknown if self.loc.settings.skip_unknown else None
        counts = []
        for f in fits:  # the points where the fit's pitch / roll puts them (a pitch error moves the far ones by cells)
            cam = self.field.mount.apply(pts, f.fit.mount)
            counts.append(grid.counts(grid.seen(cam), grid.occupied(cam), self._view(f.fit.pose)[0], f.fit.pose, unknown))
        self.rate.add(counts[int(np.argmin(costs))])
        return [max(k.missed - self.dash_cells, 0) * self.rate.miss_cost for k in counts]

    def _start(self, pts: np.ndarray, cls: np.ndarray, timestamp: float) -> None:
        """Search this frame's cloud (thinned as the search scores it), in the window (if any) and on the whole map,
        and seed the tracks.
        The window's hypotheses are searched apart so that the whole map's limit never crowds them out; the
        whole map is always searched too, since a window can hold a wrong pose that fits alone (a kidnap)."""
        loc = self.loc
        thin, thin_cls = self.search.thin(pts, cls)
        margin = self.search.margin(len(thin), self.probability)
        fresh = replace(loc.mount_filter)  # each hypothesis's own filter starts at the calibration, with its spread
        fits = []
        for window in [self.window, None] if self.window is not None else [None]:
            t0 = time.perf_counter()
            hits = self.search.search(thin, thin_cls, margin, loc.settings.max_hypotheses, window)
            self.search_time_s += time.perf_counter() - t0
            self.searches += 1
            fits += [
                f
                for f in (self._fit(pts, cls, pose, None, 0.0, fresh) for pose in hits.poses)
                if f.fit.inlier_fraction >= loc.settings.min_fit_fraction
            ]
        tracks = []
        for f, cost in zip(fits, self._score(fits, pts, cls) if fits else [], strict=True):
            motion = MotionModel(loc.motion.kind, loc.settings.odometry_noise, loc.settings.velocity_noise)
            motion.reset()
            motion.observe(timestamp, f.fit.pose, f.fit.covariance[:3, :3])
            mount = replace(fresh)
            self._update_mount(f, mount, pts, cls)
            tracks.append(Track(f.fit.pose, f.fit.covariance[:3, :3], cost, motion, mount, f.fit))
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

    def _track_fit(
        self,
        track: Track,
        pts: np.ndarray,
        cls: np.ndarray,
        frame: FrameInput,
        texture: TextureStep | None,
        dt: float,
    ) -> Fit:
        """A track's registration under its own motion model's prediction (`texture`: the floor's step, which
        measures the twist before the model knows it; the model predicts in either case, so that the fit teaches
        it the twist: a track that only ever took the texture's step never learnt its turn rate, held its heading
        through a bend and drifted 15 degrees off, its pitch filter running away with it). Where the evidence
        contradicts the prediction (a bend entered at constant velocity, an odometry slip), the prior widened by
        as much as the innovation says and the fit redone, the twist following (as the tracker does)."""
        loc = self.loc
        predicted, cov = track.motion.predict(track.pose, track.cov, frame.timestamp, frame.odometry_step, texture)
        f = self._fit(pts, cls, predicted, cov, dt, track.mount)
        ratio = loc._innovation(f.fit, predicted, cov) / loc._innovation_limit
        if not (loc.settings.fusion and ratio > 1.0):
            return f
        track.motion.widen(ratio)
        return self._fit(pts, cls, predicted, cov * ratio, dt, track.mount, start=f.fit.pose)

    def update(self, frame: FrameInput, dt: float) -> tuple[Estimate, Track | None]:
        """(this frame's estimate, the dominant track once one dominates, else None)."""
        t0 = time.perf_counter()
        loc = self.loc
        feats = frame.features
        if feats is None:
            return self._report(frame, np.zeros((0, 2)), "unreadable", t0), None
        pts, cls = loc.measurement(feats, None)[:2]
        if len(pts) < loc.settings.min_source_points:
            self._views.append((frame.timestamp, feats.bev))
            return self._report(frame, pts, "searching", t0), None
        if not self.tracks:
            self._start(pts, cls, frame.timestamp)
        else:
            # every track's twist is as known as the others' (all started together): one texture step for all
            texture = self.tracks[0].motion.texture_step(loc.bev_motion, self._views, frame)
            alive, fits = [], []
            for t in self.tracks:
                f = self._track_fit(t, pts, cls, frame, texture, dt)
                if f.fit.inlier_fraction >= loc.settings.min_fit_fraction:
                    alive.append(t)
                    fits.append(f)
            for t, f, cost in zip(alive, fits, self._score(fits, pts, cls) if fits else [], strict=True):
                t.pose, t.cov, t.fit, t.cost = f.fit.pose, f.fit.covariance[:3, :3], f.fit, cost
                t.motion.observe(frame.timestamp, f.fit.pose, f.fit.covariance[:3, :3])
                self._update_mount(f, t.mount, pts, cls)
            self.tracks = self._merge(alive)
        self._views.append((frame.timestamp, feats.bev))
        if not self.tracks:  # nothing fits: search the whole map again on the next frame
            self.window = None
            return self._report(frame, pts, "searching", t0), None
        best = min(t.cost for t in self.tracks)
        for t in self.tracks:
            t.above.append(t.cost - best)
        self._prune()
        if len(self.tracks) == 1 and len(self.tracks[0].above) >= WINDOW:
            return self._report(frame, pts, "resolved", t0), self.tracks[0]
        return self._report(frame, pts, "searching", t0), None

    def _prune(self) -> None:
        """Drop every hypothesis whose cost above the leader (the least excess), averaged over the last WINDOW
        frames, passes the margin: the innovation test's normal quantile times the measured noise of one frame's
        difference (the rivals' frame-to-frame changes since the search, pooled: their median absolute deviation,
        over sqrt 2), at least the log-odds of that probability and the cost of a map defect. The current view,
        not the sum over frames: consecutive frames see the same paint, so they are not independent evidence;
        and a view that has renewed since the search brings the new paint's evidence in full. Not divided by
        sqrt(WINDOW) for the same reason."""
        if len(self.tracks) == 1 or len(self.tracks[0].above) < WINDOW:
            return
        above = np.array([t.above for t in self.tracks])  # every track lives since the same search
        lead = int(np.argmin(above[:, -WINDOW:].mean(axis=1)))
        diff = above - above[lead]
        steps = np.diff(np.delete(diff, lead, axis=0), axis=1)  # frame-to-frame changes of the rivals' differences
        noise = MAD_TO_STD * float(np.median(np.abs(steps))) / np.sqrt(2.0)
        p = self.probability
        margin = max(float(norm.ppf(p)) * noise, float(np.log(p / (1 - p))), self.defect_cost)
        worse = diff[:, -WINDOW:].mean(axis=1) > margin
        leader = self.tracks[lead].pose
        self.tracks = [t for t, w in zip(self.tracks, worse, strict=True) if not (w and self.tells_apart(leader, t.pose, margin))]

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
