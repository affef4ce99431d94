"""Seeded synthetic registration problems at the paper's scale: a rasterised lane map ROI and a BEV-like source.

The map is a curved two-lane road (solid outer lines, dashed centre line), optionally crossed by a second
road, rasterised onto a grid of pixel centres like a map cloud extracted from an aerial image. The source is
what the onboard BEV would see of it: random points on the painted stripes inside a trapezoid ahead of the
vehicle, in the vehicle frame, with Gaussian noise and uniform clutter outliers. The true pose maps the
source onto the map.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lanebench.geometry import compose, transform_points


@dataclass(frozen=True)
class ProblemSpec:
    """Size and difficulty of one synthetic problem (metres, radians)."""

    n_source: int = 2000
    roi: float = 4.0  # side of the square map ROI, aligned with the vehicle heading, centred on the view
    map_resolution: float = 0.005  # metres per map pixel
    line_width: float = 0.03
    lane_width: float = 0.35  # distance between neighbouring marking centres
    dash_length: float = 0.15
    gap_length: float = 0.15
    crossing: bool = False  # add a second road crossing the ROI (denser map, more structure)
    noise: float = 0.004  # std of the source points' position noise
    outliers: float = 0.05  # fraction of source points that are clutter, uniform over the view
    view_near: float = 0.15  # BEV view trapezoid: x range ahead of the vehicle ...
    view_far: float = 1.6
    view_half_width_near: float = 0.25  # ... and its half width at the near and far edges
    view_half_width_far: float = 0.9

    def __post_init__(self) -> None:
        reach = np.hypot(0.5 * (self.view_far - self.view_near), self.view_half_width_far)
        if self.roi / 2 < reach + 0.1:
            raise ValueError(f"ROI {self.roi} m does not contain the BEV view (needs >= {2 * (reach + 0.1):.2f} m)")
        if not (self.n_source >= 3 and 0.0 <= self.outliers < 1.0 and self.map_resolution > 0):
            raise ValueError(f"impossible problem spec: {self}")

    @property
    def roi_centre(self) -> np.ndarray:
        """ROI centre in the vehicle frame: the middle of the BEV view."""
        return np.array([0.5 * (self.view_near + self.view_far), 0.0])


@dataclass(frozen=True)
class Problem:
    """One registration problem: the map ROI (world), the source (vehicle frame) and the true pose."""

    target: np.ndarray  # Mx2 world points
    source: np.ndarray  # Nx2 vehicle-frame points
    true_pose: np.ndarray  # (x, y, yaw): maps source onto target
    spec: ProblemSpec


def _road(origin: np.ndarray, heading: float, half_length: float, bend: float, phase: float) -> tuple[np.ndarray, np.ndarray]:
    """Sampled centreline (points every 2 mm, unit left normals) of a gently curved road through `origin`."""
    s = np.arange(-half_length, half_length, 0.002)
    lateral = bend * np.sin(s / 1.3 + phase)
    c, sn = np.cos(heading), np.sin(heading)
    pts = origin + np.column_stack([s, lateral]) @ np.array([[c, sn], [-sn, c]])
    tangent = np.gradient(pts, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    return pts, normal


def _stripes(spec: ProblemSpec, centre: np.ndarray, normal: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(centre points, normals, painted mask) of the three markings of a road: solid, dashed centre, solid."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(centre, axis=0), axis=1))])
    dashed = (arc % (spec.dash_length + spec.gap_length)) < spec.dash_length
    solid = np.ones(len(arc), bool)
    lines = ((spec.lane_width, solid), (0.0, dashed), (-spec.lane_width, solid))
    return [(centre + off * normal, normal, mask) for off, mask in lines]


def _paint(stripes: list[tuple[np.ndarray, np.ndarray, np.ndarray]], width: float, step: float) -> np.ndarray:
    """Dense points covering the painted stripes (along-track spacing of the centreline, `step` across)."""
    across = np.arange(-width / 2, width / 2 + 1e-12, step)
    parts = [(c[m][:, None, :] + across[None, :, None] * n[m][:, None, :]).reshape(-1, 2) for c, n, m in stripes]
    return np.concatenate(parts)


def make_problem(spec: ProblemSpec, seed: int) -> Problem:
    """A seeded problem: random world placement, road bend, vehicle heading noise and source sampling."""
    rng = np.random.default_rng(seed)
    origin = rng.uniform(-20.0, 20.0, 2)
    heading = rng.uniform(-np.pi, np.pi)
    half = spec.roi
    centre, normal = _road(origin, heading, half, bend=rng.uniform(0.15, 0.4), phase=rng.uniform(0, 2 * np.pi))
    stripes = _stripes(spec, centre, normal)
    i0 = len(centre) // 2
    # Vehicle in the right-hand lane at the middle of the road, heading along it (+- 2 degrees).
    tangent = np.array([normal[i0, 1], -normal[i0, 0]])
    pos = centre[i0] - 0.5 * spec.lane_width * normal[i0]
    true_pose = np.array([pos[0], pos[1], np.arctan2(tangent[1], tangent[0]) + rng.normal(0.0, np.radians(2.0))])
    if spec.crossing:
        angle = true_pose[2] + rng.uniform(np.radians(60), np.radians(120))
        at = transform_points(true_pose, np.array([[rng.uniform(0.6, 1.4), 0.0]]))[0]
        c2, n2 = _road(at, angle, half, bend=rng.uniform(0.0, 0.2), phase=rng.uniform(0, 2 * np.pi))
        stripes += _stripes(spec, c2, n2)
    # Map: paint finely, snap to the pixel grid (pixel centres), keep unique pixels inside the ROI square.
    res = spec.map_resolution
    dense = _paint(stripes, spec.line_width, res / 3)
    cells = np.floor(dense / res).astype(np.int64)
    lo = cells.min(axis=0)
    span = int(cells[:, 0].max() - lo[0]) + 1
    linear = np.unique((cells[:, 1] - lo[1]) * span + (cells[:, 0] - lo[0]))
    world = (np.column_stack([linear % span, linear // span]) + lo + 0.5) * res
    local = (world - true_pose[:2]) @ _rot(true_pose[2]) - spec.roi_centre
    target = world[np.all(np.abs(local) <= spec.roi / 2, axis=1)]
    # Source: random points on the paint inside the BEV trapezoid, plus noise and clutter.
    n_out = round(spec.outliers * spec.n_source)
    n_in = spec.n_source - n_out
    painted = _paint(stripes, spec.line_width, spec.line_width / 6)
    vehicle = (painted - true_pose[:2]) @ _rot(true_pose[2])
    seen = vehicle[_in_view(spec, vehicle)]
    jitter = rng.uniform(-0.5, 0.5, (n_in, 2)) * np.array([0.002, spec.line_width / 6])
    inliers = seen[rng.choice(len(seen), n_in, replace=len(seen) < n_in)] + jitter + rng.normal(0.0, spec.noise, (n_in, 2))
    clutter = np.empty((0, 2))
    while len(clutter) < n_out:
        lo, hi = [spec.view_near, -spec.view_half_width_far], [spec.view_far, spec.view_half_width_far]
        cand = rng.uniform(lo, hi, (4 * n_out + 8, 2))
        clutter = np.concatenate([clutter, cand[_in_view(spec, cand)]])
    source = np.concatenate([inliers, clutter[:n_out]])
    return Problem(target=target, source=source[rng.permutation(len(source))], true_pose=true_pose, spec=spec)


def _rot(yaw: float) -> np.ndarray:
    """2x2 rotation matrix."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def _in_view(spec: ProblemSpec, pts: np.ndarray) -> np.ndarray:
    """Mask of vehicle-frame points inside the BEV view trapezoid."""
    x, y = pts[:, 0], pts[:, 1]
    frac = (x - spec.view_near) / (spec.view_far - spec.view_near)
    half = spec.view_half_width_near + frac * (spec.view_half_width_far - spec.view_half_width_near)
    return (x >= spec.view_near) & (x <= spec.view_far) & (np.abs(y) <= half)


def perturbed_start(problem: Problem, seed: int, xy: float = 0.05, yaw: float = np.radians(3.0)) -> np.ndarray:
    """A start pose offset from the truth by exactly `xy` metres (random direction) and +-`yaw` radians."""
    rng = np.random.default_rng(seed)
    direction = rng.uniform(0, 2 * np.pi)
    offset = np.array([xy * np.cos(direction), xy * np.sin(direction), yaw * rng.choice([-1.0, 1.0])])
    return compose(problem.true_pose, offset)


def pose_error(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(position error in metres, absolute heading error in radians)."""
    dyaw = (estimate[2] - truth[2] + np.pi) % (2 * np.pi) - np.pi
    return float(np.hypot(*(estimate[:2] - truth[:2]))), float(abs(dyaw))
