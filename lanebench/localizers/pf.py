"""lanebench's particle filter (`localizer=pf`): Monte Carlo localization on the lane map, after AMCL and YabLoc.

Per frame: move every particle by the motion step (odometry or constant velocity) with noise drawn
from the motion model's AMCL-style covariance; weight it by a likelihood field of the frame's lane
points, class by class (LaneMap's per-class distance rasters), robust to outliers (a Gaussian hit term
mixed with a uniform term, AMCL's z_hit / z_rand), with one point per marking-width square (the robust
tracker's `correlation` points), so that a hundred pixels of one marking do not vote a hundred times.
Resample with the low-variance sampler when the effective sample size falls below half the particles,
to a count chosen by KLD sampling (Fox 2003), and, when the short-term fit drops below the long-term one
(AMCL's w_fast / w_slow) once the mode has lost its markings for the fast average's window (1 / alpha_fast
frames), give that share of the weight to freshly drawn uniform particles.

Without a first pose the filter starts globally: particles spread uniformly over the map poses near a
marking, heading uniform, one per (half a lane width)^2 cell and per heading step that turns the far
edge of the view by half a lane. A fresh cloud (global start, seed, injection) is annealed on its first
frame: weighted with a broad likelihood (the gate, a quarter lane), resampled, jittered, and again with
half the scale, down to the measurement's own sigma. While no mode dominates, each frame's evidence is
tempered so that half the cloud survives (sampling luck must not pick between hypotheses).

Camera pitch / roll wobble and the sharp likelihood: the dominant mode's predicted particles (mean and
covariance) are the prior of one field registration with the mount free (the robust tracker's
FieldRegistration). Its mount re-projects the points the particles are weighted with, and the mode's
particles are moved rigidly onto its pose before weighting (the improved proposal of Grisetti et al.
2007). The reported pose is that registration ("PF + local refinement"; `refine: false` reports the
particles' mode mean). `seed` takes hypotheses (x, y, yaw, weight) from elsewhere (a global search).
Status: `searching` while no mode holds `mode_share` of the weight or its spread exceeds the gate;
else `lost` (fit fraction), `degenerate` (weakest direction beyond a marking width) or `ok`.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.special import logsumexp
from scipy.stats import norm

from lanebench.errors import require
from lanebench.features.aerial import UnknownRegions
from lanebench.features.bev_motion import VIEWS_KEPT, BevMotion
from lanebench.features.line_classes import edge_band
from lanebench.features.mount import MountModel
from lanebench.features.onboard import OnboardExtractor
from lanebench.features.segment import grid_downsample
from lanebench.geometry import relative, rms_distance, transform_points, wrap_angle
from lanebench.lanemap import LaneMap, LineClass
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
from lanebench.localizers.motion import Motion, MotionModel, MotionNoise, composition_jacobians
from lanebench.localizers.mount import MountFilter
from lanebench.localizers.robust import RobustSettings, marking_points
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
    "n_particles",
    "ess",
    "mode_share",
    "n_injected",
    "tempering",
    "pf_x",
    "pf_y",
    "pf_yaw",
    "degeneracy",
    *MOUNT_COLUMNS,
    *CALIBRATION_COLUMNS,
    *COVARIANCE_COLUMNS,
)
CHUNK_LOOKUPS = 400_000  # particle x point lookups per likelihood batch (bounds memory at global start)


@dataclass(frozen=True)
class PFSettings:
    """Knobs of the particle filter (AMCL's names where AMCL has the knob); distances come from the map."""

    motion: str = "auto"  # auto | odometry | constant_velocity
    odometry_noise: MotionNoise = field(default_factory=lambda: RobustSettings().odometry_noise)  # calibration learnt too
    # the robust tracker's, but a tighter turn-rate walk: the particles spread by the step's noise, and 2 rad/s/sqrt(s)
    # spreads them past the bend (measured: fewer frames within 5 cm / 2 deg without odometry)
    velocity_noise: MotionNoise = field(default_factory=lambda: replace(RobustSettings().velocity_noise, rot_per_s=0.5))
    init_sigma_xy: float = RobustSettings.init_sigma_xy  # metres: spread around a given first pose
    init_sigma_yaw_deg: float = RobustSettings.init_sigma_yaw_deg
    min_particles: int = 100  # KLD sampling's floor (AMCL min_particles)
    max_particles: int = 5000  # KLD sampling's cap (AMCL max_particles); the global start may hold more
    kld_error: float = 0.05  # KLD bound between sample and posterior (AMCL kld_err)
    kld_quantile: float = 0.99  # probability the bound holds (AMCL's kld_z as a probability)
    resample_ess: float = 0.5  # resample when ESS < this share of the particles
    z_rand: float = 0.05  # weight of the uniform outlier term of a point's likelihood (AMCL laser_z_rand)
    injection: bool = True  # random particles when the fit collapses (AMCL's recovery; off by default there)
    alpha_slow: float = 0.001  # AMCL recovery_alpha_slow
    alpha_fast: float = 0.1  # AMCL recovery_alpha_fast
    mode_share: float = 0.9  # one mode must hold this share of the weight before a pose is claimed
    refine: bool = True  # report the field registration from the mode (false: the particles' mode mean)
    mount: str = "estimated"  # estimated (pitch and roll per frame from the refinement) | fixed (camera.yaml)
    mount_sigma_deg: float = RobustSettings.mount_sigma_deg
    mount_rate_deg_s: float = RobustSettings.mount_rate_deg_s
    class_aware: bool = True
    paint_band: bool = RobustSettings.paint_band  # the refinement's residual model (as the robust tracker's)
    skip_unknown: bool = True
    min_source_points: int = RobustSettings.min_source_points
    min_fit_fraction: float = RobustSettings.min_fit_fraction

    def validate(self) -> None:
        motions = (Motion.AUTO, Motion.ODOMETRY, Motion.CONSTANT_VELOCITY)
        require(self.motion in motions, "localizer.motion", f"must be one of {', '.join(motions)}, got {self.motion!r}")
        require(self.mount in ("estimated", "fixed"), "localizer.mount", f"must be 'estimated' or 'fixed', got {self.mount!r}")
        ok = 1 <= self.min_particles <= self.max_particles
        require(ok, "localizer.min_particles", "need 1 <= min_particles <= max_particles")
        for key in ("init_sigma_xy", "init_sigma_yaw_deg", "kld_error", "mount_sigma_deg", "mount_rate_deg_s"):
            v = getattr(self, key)
            require(np.isfinite(v) and v > 0, f"localizer.{key}", f"must be a finite number > 0, got {v}")
        for key in ("kld_quantile", "resample_ess", "z_rand", "alpha_slow", "alpha_fast", "mode_share", "min_fit_fraction"):
            v = getattr(self, key)
            require(0 < v < 1, f"localizer.{key}", f"must be in (0, 1), got {v}")
        require(self.alpha_slow < self.alpha_fast, "localizer.alpha_slow", "must be smaller than alpha_fast")
        self.odometry_noise.validate("localizer.odometry_noise")
        self.velocity_noise.validate("localizer.velocity_noise")


def low_variance_resample(weights: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of n draws from normalised `weights` with one random offset (Thrun's low-variance sampler):
    a particle of weight w is drawn floor(n w) or ceil(n w) times, never more or fewer."""
    cum = np.cumsum(weights)
    cum[-1] = 1.0
    u = (rng.uniform(0.0, 1.0 / n) + np.arange(n) / n).clip(max=np.nextafter(1.0, 0.0))
    return np.searchsorted(cum, u, side="right")


def kld_count(bins: np.ndarray | int, error: float, z: float) -> np.ndarray:
    """Samples needed so that, with `bins` occupied histogram bins, the KL distance between the sample and
    the posterior stays below `error` with probability norm.cdf(z) (Fox 2003, the Wilson-Hilferty form)."""
    k = np.maximum(np.asarray(bins, dtype=np.float64) - 1.0, 1e-12)
    a = 2.0 / (9.0 * k)
    return np.where(k >= 1.0, k / (2.0 * error) * (1.0 - a + np.sqrt(a) * z) ** 3, 1.0)


def tempered(log_weights: np.ndarray, loglik: np.ndarray, min_share: float) -> tuple[np.ndarray, float]:
    """(normalised weights w * L^beta, beta): the largest beta <= 1 whose conditional effective sample size
    (Zhou et al. 2016) keeps `min_share` of the particles. Evidence sharper than the cloud can sample
    would leave one lucky particle (a sampling accident, not the posterior): it is taken in part."""
    if min_share <= 0.0:
        logw = log_weights + loglik
        return np.exp(logw - logsumexp(logw)), 1.0
    w = np.exp(log_weights - logsumexp(log_weights))
    ll = loglik - loglik.max()

    def cess(beta: float) -> float:
        inc = np.exp(beta * ll)
        return float((w @ inc) ** 2 / (w @ inc**2))

    beta = 1.0
    if cess(1.0) < min_share:
        lo, hi = 0.0, 1.0
        for _ in range(30):  # bisection to ~1e-9: cess falls monotonically with beta
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if cess(mid) >= min_share else (lo, mid)
        beta = lo
    logw = log_weights + beta * loglik
    return np.exp(logw - logsumexp(logw)), beta


def compose_many(poses: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Row-wise pose ∘ step of (N, 3) arrays."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    return np.column_stack(
        [
            poses[:, 0] + c * steps[:, 0] - s * steps[:, 1],
            poses[:, 1] + s * steps[:, 0] + c * steps[:, 1],
            wrap_angle(poses[:, 2] + steps[:, 2]),
        ]
    )


@dataclass(frozen=True)
class Mode:
    """The particles around the heaviest one: their weight share, weighted mean and covariance."""

    members: np.ndarray  # bool per particle
    share: float
    mean: np.ndarray  # (3,)
    covariance: np.ndarray  # (3, 3)

    @property
    def spread(self) -> float:
        """Std (metres) of the mode's positions along their widest direction."""
        return float(np.sqrt(max(np.linalg.eigvalsh(self.covariance[:2, :2])[-1], 0.0)))


@dataclass
class ParticleFilter:
    """Monte Carlo localization on one LaneMap; `start(None)` starts globally, `seed` from hypotheses."""

    lanemap: LaneMap
    extractor: OnboardExtractor
    mount_model: MountModel
    lane_width: float
    settings: PFSettings = field(default_factory=PFSettings)
    unknown: UnknownRegions | None = None
    seed_value: int = 0
    name: str = "pf"
    columns: tuple[str, ...] = COLUMNS
    starts_globally: bool = True  # start(None) is a uniform start (the run passes None without a first pose)

    def __post_init__(self) -> None:
        s = self.settings
        s.validate()
        model = map_settings(self.lanemap, self.extractor.bev.spec.resolution, self.lane_width, s.paint_band)
        self.fine_cell = point_cell(self.lanemap)
        # the registration uses the robust tracker's points (`correlation` per marking-width square); the
        # particles are weighted with one point per square, each an independent measurement (a quarter of the lookups)
        self.cell = self.fine_cell * float(np.sqrt(model.correlation))
        self.field = FieldRegistration(self.lanemap, self.mount_model, model, estimate_mount=s.mount == "estimated")
        self.mount_filter = MountFilter(np.radians(s.mount_sigma_deg), np.radians(s.mount_rate_deg_s))
        self.sigma, self.gate = model.sigma, model.gate
        self.view_range = float(self.extractor.bev.spec.x_max)
        self.yaw_tolerance = (self.lane_width / 2) / self.view_range  # turns the far view by half a lane
        w = self.lanemap.stats.marking_width
        self.bin_size = np.array([w, w, w / self.view_range])  # KLD bins: one marking width, at the far edge for yaw
        self.z = float(norm.ppf(s.kld_quantile))
        self.motion = MotionModel(Motion(s.motion), s.odometry_noise, s.velocity_noise)
        self._resolved = Motion(s.motion)
        self._edge = edge_band(self.extractor.roi)
        self.bev_motion = BevMotion(self.extractor.bev.spec, self.extractor.roi)
        self._cells: np.ndarray | None = None
        self.start(None)

    # ------------------------------------------------------------------ initialisation

    def drivable_cells(self) -> np.ndarray:
        """Centres (K, 2) of the half-lane-width grid cells of the map within half a lane of a marking:
        where a car driving on the markings' lanes can stand (built once)."""
        if self._cells is None:
            x0, x1, y0, y1 = self.lanemap.info.extent
            step = self.lane_width / 2
            gx, gy = np.meshgrid(np.arange(x0 + step / 2, x1, step), np.arange(y0 + step / 2, y1, step))
            centres = np.column_stack([gx.ravel(), gy.ravel()])
            q, _, inside = self.lanemap.nearest(centres, LineClass.UNKNOWN)
            near = inside & (np.hypot(*(centres - q).T) <= self.lane_width / 2)
            require(near.any(), "localizer", "the map has no markings to start the particle filter on")
            self._cells = centres[near]
        return self._cells

    def global_count(self) -> int:
        """Particles of a uniform start: one per drivable cell and heading step."""
        return len(self.drivable_cells()) * int(np.ceil(2 * np.pi / self.yaw_tolerance))

    def uniform(self, n: int | None = None) -> np.ndarray:
        """(n, 3) poses uniform over the drivable cells and all headings; n=None: the stratified global
        start (every cell x every heading step once, jittered within its cell and step)."""
        cells = self.drivable_cells()
        half = self.lane_width / 4
        if n is None:
            n_yaw = int(np.ceil(2 * np.pi / self.yaw_tolerance))
            xy = np.repeat(cells, n_yaw, axis=0)
            yaw = np.tile((np.arange(n_yaw) + self._rng.uniform(size=n_yaw)) * (2 * np.pi / n_yaw), len(cells))
        else:
            xy = cells[self._rng.integers(len(cells), size=n)]
            yaw = self._rng.uniform(0.0, 2 * np.pi, size=n)
        xy = xy + self._rng.uniform(-half, half, size=xy.shape)
        return np.column_stack([xy, wrap_angle(yaw)])

    def start(self, pose: np.ndarray | None) -> None:
        """Reset to a first pose (particles around it) or, with None, to the uniform global start."""
        self._rng = np.random.default_rng(self.seed_value)
        self.motion.reset()
        self.mount_filter.reset()
        self._first = True
        self._degenerate = False  # the last frame left some direction of the pose to the prior
        self._lost_run = 0  # consecutive frames whose mode lost its markings
        self._last_t: float | None = None
        self._views: deque[tuple[float, np.ndarray]] = deque(maxlen=VIEWS_KEPT)  # earlier frames' BEVs
        self._w_slow: float | None = None
        self._w_fast: float | None = None
        self._counts: list[int] = []
        self._injected_total = 0
        self._first_fix: int | None = None
        self._estimate: np.ndarray | None = None
        self._estimate_cov = np.zeros((3, 3))  # what the motion filter is told of the estimate's spread
        self._predicted_cov: np.ndarray | None = None  # the motion model's covariance of this frame's prediction
        if pose is None:
            particles = self.uniform()
            self._set(particles, np.zeros(len(particles), bool), self.gate)
            self._searching = True
        else:
            self.seed(np.array([[*np.asarray(pose, dtype=np.float64), 1.0]]))

    def seed(self, hypotheses: np.ndarray) -> None:
        """Init hook: (H, 4) hypotheses (x, y, yaw, weight) -> max_particles particles, shared by weight,
        Gaussian about each with the init spread; the heaviest hypothesis is the mode to refine."""
        h = np.asarray(hypotheses, dtype=np.float64).reshape(-1, 4)
        ok = len(h) > 0 and bool(np.isfinite(h).all()) and bool((h[:, 3] >= 0).all()) and h[:, 3].sum() > 0
        require(ok, "hypotheses", "need finite (x, y, yaw, weight >= 0) rows with a positive total weight")
        s = self.settings
        idx = low_variance_resample(h[:, 3] / h[:, 3].sum(), s.max_particles, self._rng)
        spread = np.array([s.init_sigma_xy, s.init_sigma_xy, np.radians(s.init_sigma_yaw_deg)])
        particles = compose_many(h[idx, :3], self._rng.normal(size=(len(idx), 3)) * spread)
        self._set(particles, idx == int(np.argmax(h[:, 3])), float(np.clip(s.init_sigma_xy, self.sigma, self.gate)))
        self._searching = len(h) > 1  # several hypotheses compete until one mode dominates

    def _set(self, particles: np.ndarray, in_mode: np.ndarray, anneal_from: float | None = None) -> None:
        self.particles = particles
        self.weights = np.full(len(particles), 1.0 / len(particles))
        self._in_mode = in_mode  # member of the last dominant mode (the refinement's prior)
        self._anneal_from = anneal_from  # the next update anneals the cloud from this likelihood scale

    # ------------------------------------------------------------------ the filter's steps

    def _predict(self, frame: FrameInput) -> None:
        """Move every particle by the motion step plus its own noise draw. Constant velocity measures its twist
        from the floor texture's motion between the BEVs (`MotionModel.texture_step`) with no motion seen yet
        and after a degenerate frame, as the robust tracker does (the rectangle's lap at 10 fps: 90.9 -> 98.4 %)."""
        base = self._estimate if self._estimate is not None else np.zeros(3)  # the motion filter's last estimate
        has_odometry = frame.odometry_step is not None
        texture = self.motion.texture_step(self.bev_motion, self._views, frame, self._degenerate)
        predicted, cov_pred = self.motion.predict(base, self._estimate_cov, frame.timestamp, frame.odometry_step, texture)
        self._predicted_cov = cov_pred
        step = relative(base, predicted)
        moved, turn = composition_jacobians(base, step)
        # the particles carry the estimate's own spread: they move by the step's (in the vehicle frame they move in)
        step_cov = turn.T @ (cov_pred - moved @ self._estimate_cov @ moved.T) @ turn
        self._resolved = self.motion.resolve(has_odometry)
        noise = self._rng.normal(size=self.particles.shape) * np.sqrt(np.maximum(np.diag(step_cov), 0.0))
        self.particles = compose_many(self.particles, step + noise)

    def log_likelihood(self, particles: np.ndarray, pts: np.ndarray, cls: np.ndarray, sigma: float) -> np.ndarray:
        """(P,) log-likelihood of vehicle-frame points `pts` (classes `cls`) at each particle: per point
        log(z_hit exp(-d^2 / 2 sigma^2) + z_rand) with d its distance to the nearest centreline of its
        class (outside the map: outlier), summed over the points (one per marking-width square) and divided
        by the points per `sigma`-sized square (a particle `sigma` off moves all points of such a square alike)."""
        z_rand = self.settings.z_rand
        out = np.empty(len(particles))
        chunk = max(1, CHUNK_LOOKUPS // max(len(pts), 1))
        for a in range(0, len(particles), chunk):
            p = particles[a : a + chunk]
            c, s = np.cos(p[:, 2])[:, None], np.sin(p[:, 2])[:, None]
            wx = c * pts[None, :, 0] - s * pts[None, :, 1] + p[:, 0:1]
            wy = s * pts[None, :, 0] + c * pts[None, :, 1] + p[:, 1:2]
            d = self.lanemap.distance(np.column_stack([wx.ravel(), wy.ravel()]), np.tile(cls, len(p))).reshape(len(p), -1)
            out[a : a + chunk] = np.log((1.0 - z_rand) * np.exp(-0.5 * (d / sigma) ** 2) + z_rand).sum(axis=1)
        return out / max(1.0, (sigma / self.cell) ** 2)

    def anneal(
        self, particles: np.ndarray, pts: np.ndarray, cls: np.ndarray, lever: float, sigma0: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """(particles, log-likelihood at the measurement's sigma) after annealing a coarse cloud on one frame
        (Deutscher et al. 2000): weight with a likelihood of scale `sigma0`, resample (at most max_particles),
        jitter by the next scale (half the last), until the scale is the measurement's own."""
        sig = sigma0
        while True:
            loglik = self.log_likelihood(particles, pts, cls, sig)
            if sig <= self.sigma:
                return particles, loglik
            n = min(len(particles), self.settings.max_particles)
            weights, _ = tempered(np.zeros(len(particles)), loglik, self.settings.resample_ess)
            idx = low_variance_resample(weights, n, self._rng)
            sig = max(sig / 2, self.sigma)
            jitter = self._rng.normal(size=(n, 3)) * np.array([sig, sig, sig / max(lever, sig)])
            particles = compose_many(particles[idx], jitter)

    def mode(self, in_mode: np.ndarray | None = None) -> Mode:
        """The mode of the weighted particles: around the heaviest one (within half a lane and the yaw
        that turns the far view by half a lane), or the given members."""
        p, w = self.particles, self.weights
        if in_mode is None:
            best = p[int(np.argmax(w))]
            d_yaw = np.abs(wrap_angle(p[:, 2] - best[2]))
            in_mode = (np.hypot(*(p[:, :2] - best[:2]).T) < self.lane_width / 2) & (d_yaw < self.yaw_tolerance)
        else:
            best = p[int(np.argmax(np.where(in_mode, w, -1.0)))]
        wm = w[in_mode]
        share = float(wm.sum())
        wn = wm / share
        d = p[in_mode] - best
        d[:, 2] = wrap_angle(d[:, 2])
        mu = wn @ d
        centred = d - mu
        cov = (centred * wn[:, None]).T @ centred
        mean = best + mu
        mean[2] = float(wrap_angle(mean[2]))
        return Mode(in_mode, share, mean, cov)

    def _inject(self, pts: np.ndarray, cls: np.ndarray, lever: float) -> int:
        """AMCL's recovery, once the tracked mode has lost its markings for a while: when the short-term fit falls below
        the long-term one, a share 1 - w_fast / w_slow of the weight goes to that share of the uniform global
        start, annealed on this frame (a sensor reset, Lenser and Veloso 2000: random poses alone would never
        land within the sharp likelihood). Fired on a single weak frame, the reset handed the trefoil's
        weight to a look-alike place 1.3 m away (results/robust.md before the gate: 93.8 % instead of 100 %)."""
        s = self.settings
        if not (s.injection and self._w_slow and self._w_fast is not None):
            return 0
        share = max(0.0, 1.0 - self._w_fast / self._w_slow)
        n = round(share * self.global_count())
        if n == 0:
            return 0
        fresh, loglik = self.anneal(self.uniform(n), pts, cls, lever, self.gate)
        self.particles = np.vstack([self.particles, fresh])
        fresh_w, _ = tempered(np.zeros(len(fresh)), loglik, s.resample_ess)
        self.weights = np.r_[(1.0 - share) * self.weights, share * fresh_w]
        self._in_mode = np.r_[self._in_mode, np.zeros(len(fresh), bool)]
        self._w_slow = self._w_fast = None  # AMCL resets its averages after an injection
        return n

    def _resample(self) -> None:
        """Low-variance resampling to the count KLD sampling asks for."""
        s = self.settings
        n_max = max(s.max_particles, s.min_particles)
        draw = self._rng.choice(len(self.weights), size=n_max, p=self.weights)
        key = np.floor(self.particles[draw] / self.bin_size).astype(np.int64)
        key -= key.min(axis=0)
        span = key.max(axis=0) + 1
        _, first = np.unique((key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2], return_index=True)
        new_bin = np.zeros(n_max)
        new_bin[first] = 1.0
        need = kld_count(np.cumsum(new_bin), s.kld_error, self.z)
        enough = np.arange(1, n_max + 1) >= np.clip(need, s.min_particles, n_max)
        n = int(np.argmax(enough)) + 1 if enough.any() else n_max
        idx = low_variance_resample(self.weights, n, self._rng)
        self._set(self.particles[idx], self._in_mode[idx])

    # ------------------------------------------------------------------ per frame

    def update(self, frame: FrameInput) -> Estimate:
        t0 = time.perf_counter()
        s = self.settings
        dt = 0.0 if self._last_t is None else frame.timestamp - self._last_t
        if not self._first:
            self._predict(frame)
        self._first = False
        self._last_t = frame.timestamp
        if frame.features is not None:
            self._views.append((frame.timestamp, frame.features.bev))
        prior_mode = self.mode(self._in_mode) if self._in_mode.any() else None
        predicted = prior_mode.mean if prior_mode is not None else self.mode().mean
        if frame.features is None:
            return self._keep(frame, predicted, "unreadable", t0)
        pts, cls = marking_points(frame.features, self._edge, self.extractor, self.lanemap, self.fine_cell, s.class_aware)
        skipped = 0
        if s.skip_unknown and self.unknown is not None and prior_mode is not None and len(pts):
            out = self.unknown.covers(transform_points(predicted, pts))
            skipped = int(out.sum())
            pts, cls = pts[~out], cls[~out]
        if len(pts) < s.min_source_points:
            return self._keep(frame, predicted, "lost", t0, skipped)
        lever = rms_distance(pts)
        fit, degeneracy = self._refine(pts, cls, prior_mode, lever, dt) if prior_mode is not None else (None, float("inf"))
        mount = fit.mount if fit is not None else np.zeros(2)
        if fit is not None and prior_mode is not None:
            self._propose(prior_mode, fit.pose)
        moved = self.field.mount.apply(pts, mount)
        sparse, sparse_cls = grid_downsample(moved, cls, self.cell)

        if self._anneal_from is not None:  # a fresh cloud (global start or seed): anneal it on this frame
            self.particles, loglik = self.anneal(self.particles, sparse, sparse_cls, lever, self._anneal_from)
            self.weights = np.full(len(self.particles), 1.0 / len(self.particles))
            self._in_mode = np.zeros(len(self.particles), bool)
            self._anneal_from = None
        else:
            loglik = self.log_likelihood(self.particles, sparse, sparse_cls, self.sigma)
        per_measurement = np.exp(loglik * max(1.0, (self.sigma / self.cell) ** 2) / len(sparse))  # geometric mean
        w_avg = float(self.weights @ per_measurement)
        self._w_slow = w_avg if self._w_slow is None else self._w_slow + s.alpha_slow * (w_avg - self._w_slow)
        self._w_fast = w_avg if self._w_fast is None else self._w_fast + s.alpha_fast * (w_avg - self._w_fast)
        # while hypotheses compete, sampling luck must not pick one: temper the evidence (else take it all)
        keep = s.resample_ess if self._searching else 0.0
        self.weights, beta = tempered(np.log(np.maximum(self.weights, 1e-300)), loglik, keep)
        # the tracked mode lost its markings, on every frame of the fast average's window (1 / alpha_fast frames):
        # a stretch of weak evidence at the true place must not hand the weight to a look-alike one
        collapsed = fit is not None and fit.inlier_fraction < s.min_fit_fraction
        self._lost_run = self._lost_run + 1 if collapsed else 0
        injected = self._inject(sparse, sparse_cls, lever) if self._lost_run >= round(1.0 / s.alpha_fast) else 0
        self._injected_total += injected
        n_particles = len(self.particles)
        ess = float(1.0 / np.sum(self.weights**2))
        post = self.mode()
        self._in_mode = post.members
        searching = post.share < s.mode_share or post.spread > self.gate  # converged: one mode, within a quarter lane
        self._searching = searching
        cloud = self.particles.copy()

        pose, cov = post.mean, post.covariance
        if fit is not None and s.refine:
            pose, cov = fit.pose, fit.covariance[:3, :3]
        e, inlier, _ = self.field.residuals(moved, cls, np.r_[pose, 0.0, 0.0], jacobian=False)
        fitness = float(inlier.mean())
        if searching:
            status = "searching"
        elif fitness < s.min_fit_fraction:
            status = "lost"
        else:
            status = "degenerate" if degeneracy > self.lanemap.stats.marking_width else "ok"
        self._degenerate = status == "degenerate"
        if status != "searching" and self._first_fix is None:
            self._first_fix = frame.index
        self._observe(frame, pose, None if searching or fit is None else fit.covariance[:3, :3], searching)
        if ess < s.resample_ess * n_particles or injected:
            self._resample()
        self._counts.append(n_particles)
        rms = float(np.sqrt(np.mean(e[inlier] ** 2))) if inlier.any() else float("inf")
        numbers = {
            "nn_rmse_m": rms,
            "inlier_rmse_m": rms,
            "fitness": fitness,
            "iterations": fit.iterations if fit is not None else 0,
            "converged": not searching,
            "n_source": len(pts),
            "n_skipped": skipped,
            "n_particles": n_particles,
            "ess": ess,
            "mode_share": post.share,
            "n_injected": injected,
            "tempering": beta,
            "pf_x": post.mean[0],
            "pf_y": post.mean[1],
            "pf_yaw": post.mean[2],
            "degeneracy": degeneracy,
            "pitch_offset_deg": float(np.degrees(mount[0])),
            "roll_offset_deg": float(np.degrees(mount[1])),
            **self.motion.calibration_columns(self._resolved),
            **covariance_columns(cov),
        }
        view = ViewData(moved, particles=cloud)
        return Estimate(frame.index, pose, predicted, status, cov, numbers, view, time.perf_counter() - t0)

    def _refine(self, pts: np.ndarray, cls: np.ndarray, prior_mode: Mode, lever: float, dt: float) -> tuple[FieldFit, float]:
        """(field registration from the dominant mode's predicted particles, the std of its weakest direction): with
        the camera's pitch and roll free under the mount filter's prior and the markings' flat direction moved by the
        prior alone (the robust tracker's). The prior is the mode's mean with the motion model's covariance of the
        prediction (the mode's own spread before any prediction): resampled to a few distinct particles (an
        effective sample size of 3-8 of 100-170 in a trefoil bend at 10 fps), the mode's spread let the refinement
        slide along a single arc, 6 degrees of heading within ten frames (93.9 % of that lap within 5 cm / 2 degrees
        without odometry, 96.6 % with the motion model's; with odometry 98.0 -> 100 %)."""
        res = self.lanemap.info.resolution
        floor = np.diag([res**2, res**2, (res / lever) ** 2])  # the map cannot resolve finer
        mean_m, var_m = self.mount_filter.prior(dt)
        spread = prior_mode.covariance if self._predicted_cov is None else self._predicted_cov
        prior = Prior.of(np.r_[prior_mode.mean, mean_m], np.linalg.inv(spread + floor), var_m)
        if not self.field.estimate_mount:
            fit, degeneracy, _ = self.field.fit_remapped(pts, cls, prior.mean, prior, lever, remap=False, free_mount=False)
            return fit, degeneracy
        weak = weak_pose_information(self.lane_width)
        seen = self.mount_filter.free_directions(self.field, pts, cls, prior.mean, weak)  # an axis never read is held
        if seen is None:  # no points: nothing to pin
            seen = ObservableMount.every(self.field.mount.jacobian(pts, mean_m)[1])
        fit, degeneracy, _ = self.field.fit_remapped(
            pts, cls, prior.mean, prior, lever, free_mount=seen.any, observable=seen if seen.any else None
        )
        pinned = self.field.observable_mount(pts, cls, fit.state, weak)
        self.mount_filter.update(mean_m, var_m, fit, seen, pinned)
        return fit, degeneracy

    def _propose(self, prior_mode: Mode, target: np.ndarray) -> None:
        """Improved proposal (Grisetti et al. 2007): the mode's predicted particles move rigidly so that their
        mean lands on the registration's MAP pose; the likelihood then weights them where the markings are."""
        m = prior_mode.members
        d_yaw = float(wrap_angle(target[2] - prior_mode.mean[2]))
        c, s = np.cos(d_yaw), np.sin(d_yaw)
        rel = self.particles[m, :2] - prior_mode.mean[:2]
        self.particles[m, 0] = target[0] + c * rel[:, 0] - s * rel[:, 1]
        self.particles[m, 1] = target[1] + s * rel[:, 0] + c * rel[:, 1]
        self.particles[m, 2] = wrap_angle(self.particles[m, 2] + d_yaw)

    def _observe(self, frame: FrameInput, pose: np.ndarray, cov: np.ndarray | None, searching: bool) -> None:
        """Constant velocity extrapolates estimates only once a mode is claimed (a searching cloud's mean
        jumps between hypotheses); until then it keeps the frame time and the unseen-speed noise. The twist
        follows a correction as far as the refinement's covariance `cov` says it measured it (None: exact), as
        in the robust tracker: an estimate sliding along a single arc must not become a slower twist."""
        if searching:
            self.motion.reset()
        self._estimate_cov = np.zeros((3, 3)) if cov is None else cov
        self.motion.observe(frame.timestamp, pose, cov)
        self._estimate = pose

    def _keep(self, frame: FrameInput, predicted: np.ndarray, status: str, t0: float, n_skipped: int = 0) -> Estimate:
        """No usable measurement: the particles keep their predicted spread and weights."""
        post = self.mode()
        self._observe(frame, post.mean, None, status == "searching")
        self._counts.append(len(self.particles))
        numbers = {"n_source": 0, "n_skipped": n_skipped, "fitness": 0.0, "n_particles": len(self.particles)}
        numbers.update(covariance_columns(post.covariance))
        numbers.update(self.motion.calibration_columns(self._resolved))
        view = ViewData(np.zeros((0, 2)), particles=self.particles.copy())
        return Estimate(frame.index, post.mean, predicted, status, post.covariance, numbers, view, time.perf_counter() - t0)

    def summary(self) -> dict[str, Any]:
        counts = np.asarray(self._counts) if self._counts else np.zeros(1)
        return {
            "motion": str(self._resolved),
            "mount": self.settings.mount,
            "particles_median": float(np.median(counts)),
            "particles_max": int(counts.max()),
            "particles_global_start": self.global_count(),
            "injected_particles": self._injected_total,
            "first_fix_frame": self._first_fix,
            **self.lanemap.summary(),
        }
