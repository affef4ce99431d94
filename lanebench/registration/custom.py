"""lanebench's own 2-D point-to-point ICP: all K initial poses solved together as one batch.

Each iteration transforms the source from every start at once (K x N x 2), finds nearest
target points through a precomputed index (raster lookup or KD-tree), and solves the K
weighted Procrustes problems in closed form. Starts that have converged stop moving.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from lanebench.registration.base import IcpSettings, RegistrationResult
from lanebench.registration.nearest import NearestIndex, build_index, nn_scores


@dataclass
class CustomIcp:
    """Batched numpy ICP; `nearest` picks the correspondence index ('lookup' or 'kdtree')."""

    settings: IcpSettings = field(default_factory=IcpSettings)
    nearest: str = "lookup"
    cell: float = 0.005
    name: str = "custom"
    _index: NearestIndex | None = field(default=None, init=False, repr=False)

    def set_target(self, target: np.ndarray) -> None:
        self._index = build_index(self.nearest, target, cell=self.cell, margin=2.0 * self.settings.max_correspondence_distance)

    @property
    def index(self) -> NearestIndex:
        if self._index is None:
            raise RuntimeError("set_target() must be called before register()")
        return self._index

    def register(self, source: np.ndarray, initial_poses: np.ndarray) -> list[RegistrationResult]:
        start = time.perf_counter()
        s = self.settings
        index = self.index
        src = np.asarray(source, dtype=np.float64)
        init = np.asarray(initial_poses, dtype=np.float64).reshape(-1, 3)
        k = len(init)
        yaw = init[:, 2].copy()
        t = init[:, :2].copy()
        active = np.ones(k, bool)
        converged = np.zeros(k, bool)
        iterations = np.zeros(k, int)
        for _ in range(s.max_iterations):
            ids = np.flatnonzero(active)
            if ids.size == 0:
                break
            c, sn = np.cos(yaw[ids]), np.sin(yaw[ids])
            px = c[:, None] * src[None, :, 0] - sn[:, None] * src[None, :, 1] + t[ids, 0, None]
            py = sn[:, None] * src[None, :, 0] + c[:, None] * src[None, :, 1] + t[ids, 1, None]
            p = np.stack([px, py], axis=-1)
            d, nn = index.query(p)
            w = (d < s.max_correspondence_distance).astype(np.float64)
            n_in = w.sum(axis=1)
            starved = n_in < 3
            q = index.points[nn]
            n_safe = np.maximum(n_in, 1.0)[:, None]
            mu_p = np.einsum("kn,kni->ki", w, p) / n_safe
            mu_q = np.einsum("kn,kni->ki", w, q) / n_safe
            pc = p - mu_p[:, None, :]
            qc = q - mu_q[:, None, :]
            cross = np.einsum("kn,kn->k", w, pc[..., 0] * qc[..., 1] - pc[..., 1] * qc[..., 0])
            dot = np.einsum("kn,kn->k", w, pc[..., 0] * qc[..., 0] + pc[..., 1] * qc[..., 1])
            dth = np.where(starved, 0.0, np.arctan2(cross, dot))
            cd, sd = np.cos(dth), np.sin(dth)
            dtx = mu_q[:, 0] - (cd * mu_p[:, 0] - sd * mu_p[:, 1])
            dty = mu_q[:, 1] - (sd * mu_p[:, 0] + cd * mu_p[:, 1])
            dtx = np.where(starved, 0.0, dtx)
            dty = np.where(starved, 0.0, dty)
            tx, ty = t[ids, 0], t[ids, 1]
            t[ids, 0] = cd * tx - sd * ty + dtx
            t[ids, 1] = sd * tx + cd * ty + dty
            yaw[ids] = yaw[ids] + dth
            iterations[ids] += 1
            step_small = (np.hypot(dtx, dty) < s.translation_tolerance) & (np.abs(dth) < s.rotation_tolerance)
            done = step_small & ~starved
            converged[ids[done]] = True
            active[ids[done | starved]] = False
        elapsed = (time.perf_counter() - start) / k
        results = []
        for j in range(k):
            pose = np.array([t[j, 0], t[j, 1], np.arctan2(np.sin(yaw[j]), np.cos(yaw[j]))])
            results.append(
                score(index, src, pose, s, iterations=int(iterations[j]), converged=bool(converged[j]), time_s=elapsed)
            )
        return results


def score(
    index: NearestIndex,
    source: np.ndarray,
    pose: np.ndarray,
    settings: IcpSettings,
    *,
    iterations: int,
    converged: bool,
    time_s: float,
) -> RegistrationResult:
    """Result record for a final pose, scored the same way for every backend."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    world = source @ np.array([[c, s], [-s, c]]) + pose[:2]
    rmse, inlier_rmse, fitness = nn_scores(index, world, settings.max_correspondence_distance)
    return RegistrationResult.from_pose(
        pose, nn_rmse=rmse, inlier_rmse=inlier_rmse, fitness=fitness, iterations=iterations, converged=converged, time_s=time_s
    )
