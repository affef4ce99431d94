"""Gauss-Newton registration of a lane cloud on the whole map's likelihood field, with a prior.

The state is the vehicle pose (x, y, yaw) and, optionally, the camera's pitch and roll offsets from
camera.yaml (radians), which move every ground point through `MountModel`. Each point's residual is
its distance to the nearest map marking *of its own class* (LaneMap tables), linearised along the
distance field's gradient: across the line beside a line (point-to-line, so a solid line gives no
longitudinal information), towards the dash end beyond a dash. Pairs are Cauchy-weighted with scale
`sigma`, gated at `gate`, and counted as `correlation` points per independent measurement (pixels of
one marking are not independent). The prior (motion prediction, mount calibration) enters in
information form, so the optimum is the MAP estimate and a direction the markings do not constrain
comes from the prior. The measurement information matrix at the optimum is returned for the
degeneracy analysis (Censi; Zhang et al. 2016).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from lanebench.features.mount import MountModel
from lanebench.geometry import wrap_angle
from lanebench.lanemap import ClassGroups, LaneMap, class_groups
from lanebench.recent import Recent


@dataclass(frozen=True)
class FieldSettings:
    """Residual model of the likelihood field (metres), all derived from the map and the BEV."""

    sigma: float  # Cauchy scale of a point's distance to its marking
    gate: float  # farther pairs are outliers (no correspondence)
    correlation: float = 1.0  # points per independent measurement
    band: float = 0.0  # a point this near its centreline lies on the paint itself: no misfit (map_settings)
    max_iterations: int = 10
    tolerance: float = 3e-4  # metres / radians: a smaller step has converged


@dataclass(frozen=True)
class Prior:
    """Gaussian prior on the 5-vector state (x, y, yaw, pitch, roll) in information form."""

    mean: np.ndarray
    information: np.ndarray

    @classmethod
    def of(cls, state: np.ndarray, pose_information: np.ndarray, mount_variance: np.ndarray) -> Prior:
        """At `state`: `pose_information` (3, 3) on the pose and independent variances on pitch and roll."""
        info = np.zeros((5, 5))
        info[:3, :3] = pose_information
        info[3:, 3:] = np.diag(1.0 / np.broadcast_to(np.asarray(mount_variance, dtype=np.float64), (2,)))
        return cls(np.asarray(state, dtype=np.float64), info)


@dataclass(frozen=True)
class ObservableMount:
    """The mount directions a cloud pins (orthonormal (2, k) basis in pitch / roll, k = 0 for none) and its
    mount derivative."""

    jacobian: np.ndarray  # (N, 2, 2) derivative of each point by (pitch, roll)
    basis: np.ndarray

    @classmethod
    def every(cls, jacobian: np.ndarray) -> ObservableMount:
        """Both directions free: for a method whose mount prior holds what a frame cannot pin."""
        return cls(jacobian, np.eye(2))

    @property
    def any(self) -> bool:
        return self.basis.shape[1] > 0


@dataclass(frozen=True)
class FieldFit:
    """Result of one field registration: MAP state, information and the evidence behind it."""

    state: np.ndarray  # (5,) x, y, yaw, pitch offset, roll offset (radians)
    information: np.ndarray  # (5, 5) measurement information at the optimum (no prior)
    covariance: np.ndarray  # (5, 5) posterior covariance (measurement + prior), fixed entries 0
    cost: float  # negative log posterior (robust field cost + prior), comparable across starts
    inlier_fraction: float  # points within the gate of a marking of their class
    rms: float  # RMS distance of the inliers (metres)
    n_points: int
    iterations: int

    @property
    def pose(self) -> np.ndarray:
        return self.state[:3].copy()

    @property
    def mount(self) -> np.ndarray:
        return self.state[3:].copy()


def point_cell(lanemap: LaneMap) -> float:
    """Metres between the points a cloud is thinned to: half the map's marking width, so that a
    marking-width patch (the scale of blur and paint edges) holds 4 correlated points."""
    return lanemap.stats.marking_width / 2


def map_settings(lanemap: LaneMap, bev_resolution: float, lane_width: float, paint_band: bool = False) -> FieldSettings:
    """The residual model on a map: from its measured marking width, the coarser of the BEV's and the map's
    pixel, and the lane width; `paint_band`: a point's offset within the paint's own width is no misfit."""
    w = lanemap.stats.marking_width
    pixel = max(bev_resolution, lanemap.info.resolution)
    return FieldSettings(
        sigma=float(np.hypot(w / np.sqrt(12), pixel)),  # uniform paint width + pixel
        gate=lane_width / 4,  # farther than a quarter lane from its line: belongs to no line
        correlation=(w / point_cell(lanemap)) ** 2,
        # a point is the mean of a cell half a marking wide: on the paint, two cells across the band, it sits about a
        # quarter marking width off the centreline by the paint's own width, and a cost on that offset rewards any
        # state that makes the band look narrower (a pitch or roll that scales the far ground: with one line in view
        # nothing else forbids it); with the band only the offset beyond it counts (6x less reward, a unit test)
        band=point_cell(lanemap) / 2 if paint_band else 0.0,
    )


def weak_pose_information(lane_width: float) -> np.ndarray:
    """A (3, 3) pose prior weak enough never to matter where the markings speak (a lane width, 30 degrees)."""
    return np.diag([1.0 / lane_width**2] * 2 + [1.0 / np.radians(30.0) ** 2])


def _without(h: np.ndarray, g: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The quadratic model (gradient g, Hessian h) with its part along u dropped (split h-orthogonally: what
    the model says about the other directions stays)."""
    v = h @ u
    c = float(u @ v)
    if c <= 0:
        return h, g
    return h - np.outer(v, v) / c, g - v * float(g @ u) / c


def _diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = a - b
    d[2] = wrap_angle(d[2])
    return d


RECENT_STATES = 8  # residual evaluations remembered (`FieldRegistration._recent`)


@dataclass
class FieldRegistration:
    """Registers lane clouds on one LaneMap; `estimate_mount` frees the pitch and roll offsets."""

    lanemap: LaneMap
    mount: MountModel
    settings: FieldSettings
    estimate_mount: bool = True
    # the map's answers for the last few (points, classes, state): a fit's final state is evaluated again by its
    # weakest direction's curvature and by the test of which mount directions the frame pins
    _recent: Recent[tuple[np.ndarray, np.ndarray, np.ndarray], tuple] = field(
        default_factory=lambda: Recent(RECENT_STATES), init=False, repr=False
    )
    # the points of each class of the frame being registered (every evaluation of one frame asks with its classes)
    _groups: Recent[np.ndarray, ClassGroups] = field(default_factory=lambda: Recent(1), init=False, repr=False)

    def _sigmas(self) -> list[float]:
        """Cauchy scales of the iterations: from half the gate down to sigma (graduated, so that a start a
        few centimetres off is pulled in by the dash ends instead of having them down-weighted as outliers)."""
        s = self.settings
        out = []
        scale = 0.5 * s.gate
        while scale > s.sigma:
            out.append(scale)
            scale *= 0.5
        return out + [s.sigma] * max(s.max_iterations - len(out), 1)

    def residuals(
        self,
        points: np.ndarray,
        classes: np.ndarray,
        state: np.ndarray,
        jacobian: bool = True,
        mount_jacobian: np.ndarray | None = None,
        ground: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(signed distance e, inlier mask, (N, 5) de/dstate) at `state`; the mount columns need the
        points' (N, 2, 2) derivative by pitch and roll (`mount_jacobian`), else they stay 0. `ground`:
        the points already re-projected with `state`'s mount (a fit with the mount fixed reuses them)."""
        jm = mount_jacobian
        c, s = np.cos(state[2]), np.sin(state[2])
        seen = self._recent.find(lambda k: k[0] is points and k[1] is classes and bool((k[2] == state).all()))
        if seen is None:
            g = self.mount.apply(points, state[3:]) if ground is None else ground
            p = np.column_stack([c * g[:, 0] - s * g[:, 1] + state[0], s * g[:, 0] + c * g[:, 1] + state[1]])
            groups = self._groups.find(lambda k: k is classes) or self._groups.keep(classes, class_groups(classes, len(p)))
            q, normal, inside = self.lanemap.nearest(p, classes, groups)
            r = p - q
            d = np.hypot(r[:, 0], r[:, 1])
            beside = d <= 0.5 * self.lanemap.stats.marking_width  # on the paint: the line's own normal
            direction = np.where(beside[:, None], normal, r / np.maximum(d, 1e-12)[:, None])
            e = np.einsum("ni,ni->n", direction, r)
            on_paint = None
            if self.settings.band > 0:
                # the paint's own width lies across the line: a dash end's pull along it keeps its full length
                band = self.settings.band * np.abs(np.einsum("ni,ni->n", direction, normal))
                on_paint = np.abs(e) < band
                e = np.where(on_paint, 0.0, e - np.copysign(band, e))  # the misfit beyond the paint's own width
            inlier = inside & (d < self.settings.gate)
            seen = self._recent.keep((points, classes, state.copy()), (g, direction, e, inlier, on_paint))
        g, direction, e, inlier, on_paint = seen
        if not jacobian:
            return e, inlier, None
        jac = np.zeros((len(points), 5))
        jac[:, 0], jac[:, 1] = direction[:, 0], direction[:, 1]
        dyaw = np.column_stack([-s * g[:, 0] - c * g[:, 1], c * g[:, 0] - s * g[:, 1]])
        jac[:, 2] = np.einsum("ni,ni->n", direction, dyaw)
        if jm is not None:
            for k in range(2):
                dm = np.column_stack([c * jm[:, 0, k] - s * jm[:, 1, k], s * jm[:, 0, k] + c * jm[:, 1, k]])
                jac[:, 3 + k] = np.einsum("ni,ni->n", direction, dm)
        if on_paint is not None:
            jac[on_paint] = 0.0
        return e, inlier, jac

    def observable_mount(
        self, points: np.ndarray, classes: np.ndarray, state: np.ndarray, pose_information: np.ndarray
    ) -> ObservableMount | None:
        """The mount directions (pitch / roll combinations) this cloud pins apart from the pose (None: no points).

        Pinned: under the mount's marginal uncertainty along the direction (the pose free within
        `pose_information`) the points move by less than their own noise. Along a single arc the mount
        trades with a slide of the pose along the arc, so that direction stays with the prior (Zhang
        et al.'s solution remapping, on the mount)."""
        if len(points) == 0:
            return None
        s = self.settings
        jm = self.mount.jacobian(points, state[3:])[1]
        e, inlier, jac = self.residuals(points, classes, state, mount_jacobian=jm)
        assert jac is not None
        w = inlier / (1.0 + (e / s.sigma) ** 2) / (s.sigma**2 * s.correlation)
        info = (jac * w[:, None]).T @ jac
        marginal = info[3:, 3:] - info[3:, :3] @ np.linalg.solve(info[:3, :3] + pose_information, info[:3, 3:])
        motion = np.einsum("nik,nil->kl", jm, jm) / len(points)  # mean squared point motion per mount direction
        if not (np.isfinite(marginal).all() and np.isfinite(motion).all()):  # points off the map: nothing pinned
            return ObservableMount(jm, np.zeros((2, 0)))
        # per direction v: information v'Mv against point motion v'Dv; pinned when the motion's std is below sigma
        ratio, vecs = scipy.linalg.eigh(marginal, motion + 1e-12 * np.trace(motion) * np.eye(2))
        pinned = vecs[:, ratio * s.sigma**2 > 1.0]
        return ObservableMount(jm, np.linalg.qr(pinned)[0] if pinned.shape[1] else pinned)

    def weakest(self, points: np.ndarray, classes: np.ndarray, fit: FieldFit, lever: float) -> tuple[float, np.ndarray]:
        """(std in metres, direction) of `fit`'s pose along its least constrained direction of (x, y, yaw), yaw
        counted as the displacement it causes `lever` metres away, from the real cost's curvature there (inf:
        not constrained); the direction is a 5-vector of the state (mount entries 0), a metre of such motion.

        Gauss-Newton's J'WJ can only overstate it: along a single arc every marking normal points at the arc's
        centre, so a slide along the arc moves no point off its line, yet J'WJ credits the slide with the
        pixel-scale ripple of the map's nearest-point tables (2-3 cm where the cost is flat over 10 cm). The
        cost two claimed standard deviations either way has the curvature the data really give (Censi's point:
        the covariance belongs to the cost's shape, not to its linearisation)."""
        scale = np.diag([1.0, 1.0, 1.0 / max(lever, 1e-6)])
        lam, vec = np.linalg.eigh(scale @ fit.information[:3, :3] @ scale)
        u = np.zeros(5)
        u[:3] = scale @ vec[:, 0]  # a metre of lever-scaled motion along the weakest direction
        if lam[0] <= 0 or len(points) == 0:
            return float("inf"), u
        t = 2.0 / np.sqrt(lam[0])
        costs = [self.cost(*self.residuals(points, classes, fit.state + k * t * u, jacobian=False)[:2]) for k in (-1.0, 0.0, 1.0)]
        real = (costs[0] + costs[2] - 2.0 * costs[1]) / t**2
        return (float(1.0 / np.sqrt(min(real, lam[0]))) if real > 0 else float("inf")), u

    def fit_remapped(
        self,
        points: np.ndarray,
        classes: np.ndarray,
        start: np.ndarray,
        prior: Prior,
        lever: float,
        *,
        remap: bool = True,
        free_mount: bool | None = None,
        observable: ObservableMount | None = None,
    ) -> tuple[FieldFit, float, np.ndarray | None]:
        """(fit, std of its weakest direction (`weakest`), that direction when the markings leave it free by more
        than a marking width and the fit was redone with the prior alone moving along it, else None). `remap`
        False: the plain fit, graded the same way."""
        fit = self.fit(points, classes, start, prior, free_mount=free_mount, observable=observable)
        degeneracy, direction = self.weakest(points, classes, fit, lever)
        if not (remap and degeneracy > self.lanemap.stats.marking_width):
            return fit, degeneracy, None
        # a flat direction (a slide along a single arc): its small biases would pull the pose on every frame
        remapped = self.fit(points, classes, start, prior, free_mount=free_mount, observable=observable, degenerate=direction)
        return remapped, degeneracy, direction

    def cost(self, e: np.ndarray, inlier: np.ndarray) -> float:
        """Robust negative log-likelihood of the residuals (outliers cost as much as the gate)."""
        s = self.settings
        rho = np.where(inlier, np.log1p((e / s.sigma) ** 2), np.log1p((s.gate / s.sigma) ** 2))
        return float(0.5 * rho.sum() / s.correlation)

    def fit(
        self,
        points: np.ndarray,
        classes: np.ndarray,
        start: np.ndarray,
        prior: Prior,
        *,
        free_mount: bool | None = None,
        observable: ObservableMount | None = None,
        degenerate: np.ndarray | None = None,
    ) -> FieldFit:
        """MAP state from `start` (5-vector) under `prior`; mount entries stay at `start`'s unless estimated
        (`free_mount` overrides the registration's `estimate_mount` for this call; `observable` limits the
        estimate to the mount directions the cloud pins and saves computing the mount derivative again).
        `degenerate`: a state direction the markings do not constrain (`weakest`); the measurement's part along
        it is dropped, so that the state moves along it by the prior alone (Zhang et al.'s solution remapping:
        a flat cost's small biases would otherwise pull the estimate along it on every frame)."""
        s = self.settings
        mount = (self.estimate_mount if free_mount is None else free_mount) and (observable is None or observable.any)
        basis = np.zeros((5, 3 + (2 if observable is None else observable.basis.shape[1]) * mount))
        basis[:3, :3] = np.eye(3)  # reduced parameters -> state: the pose, and the free mount directions
        if mount:
            basis[3:, 3:] = np.eye(2) if observable is None else observable.basis
        state = np.asarray(start, dtype=np.float64).copy()
        lam = basis.T @ prior.information @ basis
        h = np.zeros((basis.shape[1],) * 2)
        iterations = 0
        jm = observable.jacobian if observable is not None else None
        ground = None if mount else self.mount.apply(points, state[3:])  # a fixed mount re-projects once
        sigmas = self._sigmas()
        for iterations, sigma in enumerate(sigmas, start=1):
            # the mount's effect is smooth: relinearise now and then
            if mount and (jm is None or (iterations > 1 and iterations % 4 == 1)):
                jm = self.mount.jacobian(points, state[3:])[1]
            e, inlier, jac = self.residuals(points, classes, state, mount_jacobian=jm if mount else None, ground=ground)
            assert jac is not None
            w = inlier / (1.0 + (e / sigma) ** 2) / (sigma**2 * s.correlation)
            jf = jac @ basis
            h = (jf * w[:, None]).T @ jf
            g = jf.T @ (w * e)
            if degenerate is not None:
                h, g = _without(h, g, basis.T @ degenerate)
            grad = g + basis.T @ prior.information @ _diff(state, prior.mean)
            try:
                step = basis @ -np.linalg.solve(h + lam, grad)
            except np.linalg.LinAlgError:
                break
            state += step
            state[2] = float(wrap_angle(state[2]))
            if sigma == s.sigma and np.all(np.abs(step) < s.tolerance):
                break
        e, inlier, _ = self.residuals(points, classes, state, jacobian=False, ground=ground)
        dz = _diff(state, prior.mean)
        total = self.cost(e, inlier) + 0.5 * float(dz @ prior.information @ dz)
        info = basis @ h @ basis.T
        try:
            cov = basis @ np.linalg.inv(h + lam) @ basis.T
        except np.linalg.LinAlgError:
            cov = np.where(basis @ basis.T != 0, np.inf, 0.0)
        n = len(points)
        return FieldFit(
            state=state,
            information=info,
            covariance=cov,
            cost=total,
            inlier_fraction=float(inlier.mean()) if n else 0.0,
            rms=float(np.sqrt(np.mean(e[inlier] ** 2))) if inlier.any() else float("inf"),
            n_points=n,
            iterations=iterations,
        )
