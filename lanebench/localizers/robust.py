"""lanebench's robust tracker: motion prior, class-aware likelihood field, MAP selection, fusion, health.

Per frame: predict the pose and its covariance (odometry or constant velocity); label the onboard
marking pixels solid / dashed / unknown; register them on the whole map's likelihood field of their
own class, jointly with the camera's pitch and roll (the measurement itself then follows the
wobbling camera), from the prediction and from the prediction shifted by one dash period either
way (the ambiguity the paper's lowest-RMSE pick falls into); keep the candidate of highest
posterior (field likelihood x motion prior). The prior enters the registration in information form,
so a direction the markings do not constrain (along solid lines, a dash period) comes from the
motion. A health monitor grades every frame ok / degenerate / lost from the fit fraction, the
normalised innovation and the covariance.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from scipy.special import gammaincinv

from lanebench.errors import require
from lanebench.features.aerial import UnknownRegions
from lanebench.features.bev_motion import VIEWS_KEPT, BevMotion
from lanebench.features.line_classes import classify_pixels, edge_band
from lanebench.features.mount import MountModel
from lanebench.features.onboard import OnboardExtractor
from lanebench.features.segment import grid_downsample
from lanebench.geometry import compose, rms_distance, transform_points, wrap_angle
from lanebench.lanemap import LaneMap, LineClass, with_colour
from lanebench.localizers.base import (
    CALIBRATION_COLUMNS,
    COVARIANCE_COLUMNS,
    FIT_COLUMNS,
    MOUNT_COLUMNS,
    Estimate,
    FrameInput,
    ViewData,
    covariance_columns,
)
from lanebench.localizers.global_search import GlobalSearch, SearchWindow
from lanebench.localizers.hypotheses import HypothesisSet
from lanebench.localizers.motion import Motion, MotionModel, MotionNoise
from lanebench.localizers.mount import MountFilter
from lanebench.registration.field import (
    FieldFit,
    FieldRegistration,
    ObservableMount,
    Prior,
    map_settings,
    point_cell,
    weak_pose_information,
)

COLUMNS = (
    *FIT_COLUMNS,
    "n_candidates",
    "candidate",
    "innovation_nis",
    "degeneracy",
    *MOUNT_COLUMNS,
    *CALIBRATION_COLUMNS,
    *COVARIANCE_COLUMNS,
    "n_hypotheses",
    "best_probability",
)
INNOVATION_PROBABILITY = 0.999  # a correction beyond this chi-square quantile disagrees with the prediction
# Lost frames within one view length of driving before a recovery search, where the fit alone looks poor (a
# failed innovation test or a halved fit searches at once; no frame of robust.md's, seeds.md's and starts.md's
# laps was lost either way).
LOST_FRAMES = 2


@dataclass(frozen=True)
class RobustSettings:
    """Knobs of the robust tracker; every distance threshold is derived from the map and the lane width."""

    motion: str = "auto"  # auto | odometry | constant_velocity | none
    # the odometry's calibration is learnt: a yaw-rate bias of a MEMS gyro's order, a few % of distance scale
    odometry_noise: MotionNoise = field(default_factory=lambda: MotionNoise(yaw_bias=0.01, scale=0.05))
    velocity_noise: MotionNoise = field(
        default_factory=lambda: MotionNoise(trans_per_m=0.1, rot_per_rad=0.1, rot_per_m=0.05, trans_per_s=0.1, rot_per_s=2.0)
    )
    init_sigma_xy: float = 0.03  # metres: how far the first pose may be off
    init_sigma_yaw_deg: float = 3.0
    mount: str = "estimated"  # estimated (pitch and roll per frame) | fixed (camera.yaml)
    mount_sigma_deg: float = 2.0  # first guess of the std of the pitch / roll about camera.yaml (then measured)
    mount_rate_deg_s: float = 10.0  # first guess of how fast pitch / roll change (then measured)
    class_aware: bool = True  # match solid to solid and dashed to dashed (off: every marking alike)
    dash_candidates: bool = True  # also start one dash period ahead and behind
    selection: str = "posterior"  # posterior (likelihood x prior) | likelihood (ignores the prior, like lowest RMSE)
    fusion: bool = True  # the motion prior enters the registration (off: registration alone)
    remap: bool = True  # a direction the markings leave free (a slide along one arc) comes from the prior alone
    skip_unknown: bool = True  # drop points the prediction puts in map regions with no information
    paint_band: bool = False  # a point within a quarter marking width of its centreline is no misfit (map_settings)
    min_source_points: int = 30
    min_fit_fraction: float = 0.5  # below this share of points near their marking the frame is lost
    recovery: bool = True  # search again (around the last pose and the whole map) after LOST_FRAMES lost frames in a view
    max_hypotheses: int = 64  # hypotheses a search keeps alive at most (a compute budget)

    def validate(self) -> None:
        require(self.motion in tuple(Motion), "localizer.motion", f"must be one of {', '.join(Motion)}, got {self.motion!r}")
        require(self.mount in ("estimated", "fixed"), "localizer.mount", f"must be 'estimated' or 'fixed', got {self.mount!r}")
        require(self.selection in ("posterior", "likelihood"), "localizer.selection", "must be 'posterior' or 'likelihood'")
        for key in ("init_sigma_xy", "init_sigma_yaw_deg", "mount_sigma_deg", "mount_rate_deg_s"):
            v = getattr(self, key)
            require(np.isfinite(v) and v > 0, f"localizer.{key}", f"must be a finite number > 0, got {v}")
        require(0 < self.min_fit_fraction < 1, "localizer.min_fit_fraction", "must be in (0, 1)")
        require(self.max_hypotheses >= 1, "localizer.max_hypotheses", f"must be >= 1, got {self.max_hypotheses}")
        self.odometry_noise.validate("localizer.odometry_noise")
        self.velocity_noise.validate("localizer.velocity_noise")


def marking_points(
    feats: Any, edge: np.ndarray, extractor: OnboardExtractor, lanemap: LaneMap, cell: float, class_aware: bool
) -> tuple[np.ndarray, np.ndarray]:
    """(points, class codes) of one frame's marking pixels, one mean point per `cell` (vehicle frame); on a map
    with yellow the codes carry the colour too (yellow matches yellow, white white: lanemap.with_colour)."""
    pts = feats.points
    if len(pts) == 0:
        return pts, np.zeros(0, np.int8)
    if class_aware:
        cls = classify_pixels(feats.mask, edge, extractor.bev.spec.resolution, lanemap.stats.dash_length, feats.blobs)
        if lanemap.yellow is not None:
            cls = with_colour(cls, feats.colours)
    else:
        cls = np.full(len(pts), LineClass.UNKNOWN, np.int8)
    return grid_downsample(pts, cls, cell)


def weakest_std(information: np.ndarray, lever: float) -> float:
    """Std (metres) of a pose fix along its least constrained direction of (x, y, yaw), yaw counted as the
    displacement it causes `lever` metres away (inf when some direction is not constrained at all)."""
    scale = np.diag([1.0, 1.0, 1.0 / max(lever, 1e-6)])
    lam = np.linalg.eigvalsh(scale @ information[:3, :3] @ scale)[0]
    return float(1.0 / np.sqrt(lam)) if lam > 0 else float("inf")


@dataclass
class RobustLocalizer:
    """The robust tracker on one LaneMap; `update` is called once per frame after `start`."""

    lanemap: LaneMap
    extractor: OnboardExtractor
    mount_model: MountModel
    lane_width: float
    settings: RobustSettings = field(default_factory=RobustSettings)
    unknown: UnknownRegions | None = None
    name: str = "robust"
    columns: tuple[str, ...] = COLUMNS
    starts_globally: bool = True  # start(None) searches the whole map (localizer.init=global)

    def __post_init__(self) -> None:
        s = self.settings
        s.validate()
        self.cell = point_cell(self.lanemap)
        self.field = FieldRegistration(
            self.lanemap,
            self.mount_model,
            map_settings(self.lanemap, self.extractor.bev.spec.resolution, self.lane_width, s.paint_band),
            estimate_mount=s.mount == "estimated",
        )
        self.mount_filter = MountFilter(np.radians(s.mount_sigma_deg), np.radians(s.mount_rate_deg_s))
        self.motion = MotionModel(Motion(s.motion), s.odometry_noise, s.velocity_noise)
        self._resolved = Motion(s.motion)
        self._edge = edge_band(self.extractor.roi)
        self.bev_motion = BevMotion(self.extractor.bev.spec, self.extractor.roi)
        self._innovation_limit = float(2.0 * gammaincinv(1.5, INNOVATION_PROBABILITY))  # chi-square quantile, 3 dof
        self.probability = INNOVATION_PROBABILITY  # a hypothesis search settles at this posterior probability
        self.start(np.zeros(3))

    def start(self, pose: np.ndarray | None) -> None:
        """Reset to a first pose; None: no pose at all, the first frames search the whole map."""
        s = self.settings
        self.search: HypothesisSet | None = None if pose is not None else HypothesisSet(self, self.global_search)
        self._lost_at: list[float] = []  # odometer readings (metres driven) of recent lost frames
        self._odometer = 0.0
        self._fit_ok = 0.0  # fit fraction of the last frame graded ok / degenerate (none yet)
        self.recoveries = 0
        pose = np.zeros(3) if pose is None else pose
        self._pose = np.asarray(pose, dtype=np.float64).copy()
        self._cov = np.diag([s.init_sigma_xy**2] * 2 + [np.radians(s.init_sigma_yaw_deg) ** 2])
        self.mount_filter.reset()
        self._first = True
        self._degenerate = False  # the last frame left some direction of the pose to the prior
        self._last_t: float | None = None
        self._views: deque[tuple[float, np.ndarray]] = deque(maxlen=VIEWS_KEPT)  # earlier frames' BEVs
        self.motion.reset()

    # ------------------------------------------------------------------ per frame

    def measurement(self, feats: Any, predicted: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, int]:
        """(points, classes, number skipped in unknown map regions) of one frame, evenly subsampled
        (`predicted` None: no pose yet, nothing skipped)."""
        pts, cls = marking_points(feats, self._edge, self.extractor, self.lanemap, self.cell, self.settings.class_aware)
        if len(pts) == 0:
            return pts, cls, 0
        skipped = 0
        if self.settings.skip_unknown and self.unknown is not None and predicted is not None:
            out = self.unknown.covers(transform_points(predicted, pts))
            skipped = int(out.sum())
            pts, cls = pts[~out], cls[~out]
        return pts, cls, skipped

    def _prior(self, predicted: np.ndarray, cov: np.ndarray, dt: float, mount: MountFilter | None = None) -> Prior:
        """The registration's prior: the prediction and the mount filter's (`mount`: a hypothesis's own)."""
        mean_m, var_m = (self.mount_filter if mount is None else mount).prior(dt)
        pose_information = np.linalg.inv(cov) if self.settings.fusion else self._weak_pose_information()
        return Prior.of(np.r_[predicted, mean_m], pose_information, var_m)

    def _weak_pose_information(self) -> np.ndarray:
        return weak_pose_information(self.lane_width)

    def registration_prior(self, pose: np.ndarray) -> Prior:
        """Registration alone from `pose`: the weak pose prior and camera.yaml's mount with its calibration spread."""
        return Prior.of(np.r_[pose, 0.0, 0.0], self._weak_pose_information(), np.radians(self.settings.mount_sigma_deg) ** 2)

    def _starts(self, predicted: np.ndarray, cov: np.ndarray, bound: float) -> list[np.ndarray]:
        """One dash period ahead of and behind the prediction, unless the prior alone rules the shift out:
        a start that must stay at least half a period away from the prediction costs at least the prior
        penalty of half a period, and is skipped when that already exceeds `bound` (the best cost so far)."""
        period = self.lanemap.stats.dash_period
        if not self.settings.dash_candidates or period is None:
            return []
        along = np.array([np.cos(predicted[2]), np.sin(predicted[2])])
        var_along = float(along @ cov[:2, :2] @ along) if self.settings.fusion else np.inf
        if 0.5 * (0.5 * period) ** 2 / var_along > bound:
            return []
        return [compose(predicted, np.array([k * period, 0.0, 0.0])) for k in (-1, 1)]

    def _select(self, fits: list[FieldFit]) -> int:
        """Index of the chosen candidate: highest posterior, or (ablation) best fit regardless of the prior."""
        if self.settings.selection == "likelihood":
            return min(range(len(fits)), key=lambda j: (-fits[j].inlier_fraction, fits[j].rms))
        return min(range(len(fits)), key=lambda j: fits[j].cost)

    def update(self, frame: FrameInput) -> Estimate:
        if self.search is not None:
            return self._searching(frame)
        origin = self._pose[:2].copy()  # for the distance driven (recovery hook)
        t0 = time.perf_counter()
        s = self.settings
        dt = 0.0 if self._last_t is None else frame.timestamp - self._last_t
        if self._first:
            predicted, cov_pred = self._pose.copy(), self._cov.copy()
        else:
            texture = self.motion.texture_step(self.bev_motion, self._views, frame, self._degenerate)
            predicted, cov_pred = self.motion.predict(self._pose, self._cov, frame.timestamp, frame.odometry_step, texture)
            self._resolved = self.motion.resolve(frame.odometry_step is not None)
        self._first = False
        self._last_t = frame.timestamp
        if frame.features is None:
            return self._keep(frame, predicted, cov_pred, "unreadable", t0)
        pts, cls, skipped = self.measurement(frame.features, predicted)
        if len(pts) < s.min_source_points:
            return self._keep(frame, predicted, cov_pred, "lost", t0, n_skipped=skipped)
        prior = self._prior(predicted, cov_pred, dt)
        # the mount is freed only where the image pins it apart from the pose; else the filtered mount stands
        seen = self.observable_mount(pts, cls, np.r_[predicted, prior.mean[3:]]) if self.field.estimate_mount else None
        free = seen is not None and seen.any
        lever = rms_distance(pts)  # how far the points sit from the vehicle origin
        remap = s.fusion and s.remap  # Zhang et al.'s solution remapping (FieldRegistration.fit_remapped)
        first, degeneracy, remapped = self.field.fit_remapped(
            pts, cls, np.r_[predicted, prior.mean[3:]], prior, lever, remap=remap, free_mount=free, observable=seen
        )
        fits = [first]
        # a frame that leaves the pose free along some direction cannot tell dash-period shifts apart either
        starts = [predicted, *([] if remapped is not None else self._starts(predicted, cov_pred, first.cost))]
        # the mount belongs to the image, not to the candidate: shifted starts keep the prediction's
        fits += [self.field.fit(pts, cls, np.r_[p, first.mount], prior, free_mount=False) for p in starts[1:]]
        chosen = self._select(fits)
        best = fits[chosen]
        innovation = self._innovation(best, predicted, cov_pred)
        if s.fusion and innovation > self._innovation_limit:
            # the evidence disagrees with the prediction: widen the prior as much as the disagreement says, refit
            wide = cov_pred * (innovation / self._innovation_limit)
            self.motion.widen(innovation / self._innovation_limit)
            prior = self._prior(predicted, wide, dt)
            fits = [
                self.field.fit(
                    pts,
                    cls,
                    f.state,
                    prior,
                    free_mount=free and j == 0,
                    observable=seen if j == 0 else None,
                    degenerate=remapped if j == 0 else None,
                )
                for j, f in enumerate(fits)
            ]
            chosen = self._select(fits)
            best = fits[chosen]
        if chosen != 0:  # a shifted candidate won: its own weakest direction grades it
            degeneracy = self.field.weakest(pts, cls, best, lever)[0]
        cov = best.covariance[:3, :3]  # the mount was free in the fit: its uncertainty is in the pose's marginal
        status = self._health(best, cov, innovation, degeneracy)
        self._degenerate = status == "degenerate"
        self._pose, self._cov = best.pose, cov
        weak = self._weak_pose_information()
        pinned = self.field.observable_mount(pts, cls, fits[0].state, weak) if seen is not None else None
        self.mount_filter.update_from(prior, fits[0], seen, pinned)
        self.motion.observe(frame.timestamp, best.pose, cov)
        self._views.append((frame.timestamp, frame.features.bev))
        numbers = {
            "nn_rmse_m": best.rms,
            "inlier_rmse_m": best.rms,
            "fitness": best.inlier_fraction,
            "iterations": best.iterations,
            "converged": best.iterations < self.field.settings.max_iterations,
            "n_source": best.n_points,
            "n_skipped": skipped,
            "n_candidates": len(fits),
            "candidate": chosen,
            "innovation_nis": innovation,
            "degeneracy": degeneracy,
            "pitch_offset_deg": float(np.degrees(best.mount[0])),
            "roll_offset_deg": float(np.degrees(best.mount[1])),
            **self.motion.calibration_columns(self._resolved),
            **covariance_columns(cov),
        }
        view = ViewData(self.field.mount.apply(pts, best.mount), initial_guesses=np.array(starts))
        # a lost frame calls for a search only when its evidence contradicts the prediction: a correction the
        # prediction's covariance calls impossible, under half the fit fraction a frame needs (clutter that
        # hides half the markings leaves a tracker that agrees with its prediction: the unseen trefoil's lap end),
        # or under half the fit fraction of the last frame graded ok: consecutive frames share most of their
        # view, so a right pose cannot lose half its fitting points that fast (a kidnap: 1.0 to 0.35 in one frame,
        # the prior holding the old pose; the trefoil's clutter keeps two thirds of it)
        # That last one and the innovation search at once: neither has false alarms to wait out (no lost frame in
        # the tracker's laps), and a frame later the widened prior has re-locked on a look-alike next to the old
        # pose (kidnaps a third of a lap on: a straight read as degenerate 4.4 m off for the rest of the run)
        fit = best.inlier_fraction
        halved = fit < 0.5 * self._fit_ok
        jumped = innovation > self._innovation_limit
        contradicts = jumped or fit < 0.5 * s.min_fit_fraction or halved
        if status != "lost":
            self._fit_ok = fit
        lost = status == "lost"
        self._watch(lost and contradicts, float(np.hypot(*(best.pose[:2] - origin))), at_once=lost and (halved or jumped))
        return Estimate(frame.index, best.pose, predicted, status, cov, numbers, view, time.perf_counter() - t0)

    def observable_mount(
        self, pts: np.ndarray, cls: np.ndarray, state: np.ndarray, mount: MountFilter | None = None
    ) -> ObservableMount | None:
        """The mount directions the tracker frees with the pose (None: no points), under `mount` (a hypothesis's
        own filter; default the tracker's): every one the filter has measured the wobble of, and those the frame
        pins by itself (`MountFilter.freed`). Where the frame cannot tell the mount from the pose (a single arc),
        the filter's measured spread and the motion prior decide; holding such a direction at a stale value
        instead put the whole pitch error into the heading (oval, ±1.5° wobble, 10 fps, constant velocity:
        91.7 % of frames within 5 cm / 2°)."""
        f = self.mount_filter if mount is None else mount
        return f.free_directions(self.field, pts, cls, state, self._weak_pose_information())

    # ------------------------------------------------------------------ global initialisation and recovery

    @cached_property
    def global_search(self) -> GlobalSearch:
        """Branch and bound over this map's likelihood grids (built on first use, kept on the LaneMap)."""
        spec = self.extractor.bev.spec
        reach = float(np.hypot(max(abs(spec.x_min), abs(spec.x_max)), max(abs(spec.y_min), abs(spec.y_max))))
        period = self.lanemap.stats.dash_period
        separation = 0.5 * min(self.lane_width, period if period is not None else self.lane_width)
        f = self.field.settings
        mask = self.unknown.mask if self.unknown is not None else None
        # a car drives in a lane: its origin is within a lane width of some marking
        return GlobalSearch.for_map(self.lanemap, f.sigma, f.gate, reach, separation, mask, road=self.lane_width)

    @property
    def view_lever(self) -> float:
        """Distance to the middle of the view: a heading change moves the points there by this many metres per radian."""
        spec = self.extractor.bev.spec
        return 0.5 * (spec.x_min + spec.x_max)

    def _watch(self, lost: bool, step: float, at_once: bool = False) -> None:
        """Count lost frames (`lost`: this one is); after LOST_FRAMES within one view length of driving (`step`:
        metres since the last frame; a tracker that keeps slipping back to `ok` on a wrong pose is caught too), or
        at once (`at_once`), search a window around the dead-reckoned pose (its 3-sigma spread, at least the
        camera's view; the heading as far as that moves the farthest point) and the whole map."""
        spec = self.extractor.bev.spec
        self._odometer += step
        recent = [d for d in self._lost_at if self._odometer - d <= spec.x_max - spec.x_min]
        self._lost_at = [*recent, self._odometer] if lost else recent
        if not (self.settings.recovery and (len(self._lost_at) >= LOST_FRAMES or at_once)):
            return
        radius = max(3.0 * float(np.sqrt(np.linalg.eigvalsh(self._cov[:2, :2])[-1])), spec.x_max - spec.x_min)
        radius_yaw = max(3.0 * float(np.sqrt(self._cov[2, 2])), radius / self.global_search.max_range)
        self.search = HypothesisSet(self, self.global_search, SearchWindow(self._pose.copy(), radius, min(radius_yaw, np.pi)))
        self.recoveries += 1
        self._lost_at = []

    def _searching(self, frame: FrameInput) -> Estimate:
        """A frame while hypotheses compete; when one dominates, tracking resumes from it."""
        assert self.search is not None
        dt = 0.0 if self._last_t is None else frame.timestamp - self._last_t
        est, winner = self.search.update(frame, dt)
        self._last_t = frame.timestamp
        self._resolved = self.motion.resolve(frame.odometry_step is not None)
        if winner is None or frame.features is None:
            self._pose = est.pose.copy()
            return est
        self._pose, self._cov, self.motion, self._first = winner.pose.copy(), winner.cov.copy(), winner.motion, False
        self.mount_filter = winner.mount
        self._views.append((frame.timestamp, frame.features.bev))
        lever = rms_distance(est.view.source_vehicle)
        est.status = self._health(winner.fit, winner.cov, 0.0, weakest_std(winner.fit.information, lever))
        self._fit_ok = winner.fit.inlier_fraction if est.status != "lost" else 0.0
        est.covariance = winner.cov.copy()
        est.numbers.update(covariance_columns(winner.cov))
        self.search = None
        return est

    def _innovation(self, fit: FieldFit, predicted: np.ndarray, cov_pred: np.ndarray) -> float:
        """Normalised innovation squared of the correction: under the model it is chi-square, 3 dof."""
        d = fit.pose - predicted
        d[2] = float(wrap_angle(d[2]))
        spread = cov_pred - fit.covariance[:3, :3]  # covariance of the correction
        return float(d @ np.linalg.pinv(spread, rcond=1e-9, hermitian=True) @ d)

    def _health(self, fit: FieldFit, cov: np.ndarray, innovation: float, weakest: float) -> str:
        """The frame's status from its fit, posterior covariance, innovation and `weakest`: the std in metres of
        the markings' own pose fix along its weakest direction (FieldRegistration.weakest).

        Degenerate: the markings alone cannot place the points to within one marking width along some
        direction of (x, y, yaw): along a solid straight, or a rotation about the centre of a single arc.
        That direction came from the prior."""
        spread = float(np.sqrt(np.linalg.eigvalsh(cov[:2, :2])[-1]))
        s = self.settings
        if fit.inlier_fraction < s.min_fit_fraction or spread > self.lane_width / 4 or innovation > self._innovation_limit:
            return "lost"
        return "degenerate" if weakest > self.lanemap.stats.marking_width else "ok"

    def _keep(
        self, frame: FrameInput, predicted: np.ndarray, cov: np.ndarray, status: str, t0: float, n_skipped: int = 0
    ) -> Estimate:
        """No usable measurement: the prediction stands, with its grown covariance."""
        self._pose, self._cov = predicted, cov
        self.motion.observe(frame.timestamp, predicted, cov)
        numbers = {"n_source": 0, "n_skipped": n_skipped, "fitness": 0.0, **covariance_columns(cov)}
        numbers.update(self.motion.calibration_columns(self._resolved))
        return Estimate(
            frame.index, predicted.copy(), predicted, status, cov, numbers, ViewData(np.zeros((0, 2))), time.perf_counter() - t0
        )

    def summary(self) -> dict[str, Any]:
        return {
            "motion": str(self._resolved),
            "mount": self.settings.mount,
            "recoveries": self.recoveries,
            **self.lanemap.summary(),
        }
