"""lanebench's own 2-D point-to-point ICP: all K initial poses solved together as one batch.

Each iteration transforms the source from every still-active start at once (K x N complex64 points in
the index's local frame), reads the nearest target points from the index (for the raster lookup one
`cv2.remap` call), weights the pairs (max correspondence distance; optional trimming and Huber / Cauchy
weights in the spirit of libpointmatcher's TrimmedDist and robust outlier filters) and solves the K
weighted Procrustes problems in closed form with two batched matmuls. Starts stop as soon as their step
is below the tolerances (converged) or fewer than 3 pairs remain (starved). The lookup is rebuilt only
when the target cloud changes. Single-threaded: OpenCV runs with one thread inside set_target / register.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from lanebench.registration.base import IcpSettings, RegistrationResult
from lanebench.registration.nearest import NearestIndex, TargetCache, opencv_single_thread
from lanebench.registration.scoring import (
    LocalSource,
    local_poses,
    p2p_step,
    residuals,
    score,
    score_poses,
    squared_norm,
    world_poses,
)

__all__ = ["ROBUST_KERNELS", "CustomIcp", "score"]

ROBUST_KERNELS = ("none", "huber", "cauchy")


@dataclass
class CustomIcp:
    """Batched 2-D ICP; `nearest` picks the correspondence index ('lookup' or 'kdtree').

    `robust` ('none', 'huber', 'cauchy') reweights pairs with scale `robust_scale` (metres);
    `trim_ratio` < 1 keeps only that fraction of each start's closest pairs (TrimmedDist).
    """

    settings: IcpSettings = field(default_factory=IcpSettings)
    nearest: str = "lookup"
    cell: float = 0.005
    name: str = "custom"
    robust: str = "none"
    robust_scale: float = 0.02
    trim_ratio: float = 1.0
    _cache: TargetCache = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.robust not in ROBUST_KERNELS:
            raise ValueError(f"unknown robust kernel {self.robust!r} (expected one of {', '.join(ROBUST_KERNELS)})")
        if not 0.0 < self.trim_ratio <= 1.0 or self.robust_scale <= 0:
            raise ValueError(f"need 0 < trim_ratio <= 1 and robust_scale > 0, got {self.trim_ratio}, {self.robust_scale}")
        self._cache = TargetCache(self.nearest, self.cell, 2.0 * self.settings.max_correspondence_distance)

    def set_map(self, cloud: np.ndarray) -> None:
        self._cache.set_map(cloud)

    def set_target(self, target: np.ndarray) -> None:
        self._cache.update(target)

    @property
    def index(self) -> NearestIndex:
        return self._cache.index

    def weights(self, d2: np.ndarray, scale: float) -> np.ndarray:
        """(K, N) float32 pair weights from squared local distances (local units of `scale` metres)."""
        gate = d2 < np.float32((self.settings.max_correspondence_distance / scale) ** 2)
        if self.trim_ratio < 1.0:
            kth = max(int(np.ceil(self.trim_ratio * d2.shape[1])) - 1, 0)
            gate &= d2 <= np.partition(d2, kth, axis=1)[:, kth : kth + 1]
        if self.robust == "none":
            return gate.astype(np.float32)
        k2 = np.float32((self.robust_scale / scale) ** 2)
        # Huber: 1 inside the scale, scale / distance beyond; Cauchy: 1 / (1 + (distance / scale)^2).
        w = np.sqrt(k2 / np.maximum(d2, k2)) if self.robust == "huber" else 1.0 / (1.0 + d2 / k2)
        return np.where(gate, w, np.float32(0.0))

    def register(self, source: np.ndarray, initial_poses: np.ndarray) -> list[RegistrationResult]:
        with opencv_single_thread():
            return self._register(source, initial_poses)

    def _register(self, source: np.ndarray, initial_poses: np.ndarray) -> list[RegistrationResult]:
        """register() body (OpenCV single-threaded)."""
        start = time.perf_counter()
        s = self.settings
        index = self.index
        src = LocalSource.of(source, index.scale)
        rot, t = local_poses(index, initial_poses)
        k = len(rot)
        converged = np.zeros(k, bool)
        iterations = np.zeros(k, int)
        t_tol = s.translation_tolerance / index.scale
        ids = np.arange(k) if len(src.s) >= 3 else np.arange(0)
        rot_a, t_a = rot.copy(), t.copy()  # poses of the active starts `ids`
        for _ in range(s.max_iterations):
            if ids.size == 0:
                break
            r = residuals(index, src, rot_a, t_a)
            d_rot, d_t, weight = p2p_step(src, rot_a, self.weights(squared_norm(r), index.scale), r)
            moving = weight >= 3
            if not moving.all():
                d_rot, d_t = np.where(moving, d_rot, 1.0), np.where(moving, d_t, 0.0)
            rot_a = d_rot * rot_a
            rot_a /= np.abs(rot_a)
            t_a = t_a + d_t
            iterations[ids] += moving
            done = moving & (np.abs(d_t) < t_tol) & (np.abs(np.angle(d_rot)) < s.rotation_tolerance)
            stop = done | ~moving
            if stop.any():
                converged[ids[done]] = True
                rot[ids], t[ids] = rot_a, t_a
                keep = ~stop
                ids, rot_a, t_a = ids[keep], rot_a[keep], t_a[keep]
        rot[ids], t[ids] = rot_a, t_a
        poses = world_poses(index, rot, t)
        results = score_poses(index, src, poses, s, iterations=iterations, converged=converged, time_s=0.0)
        elapsed = (time.perf_counter() - start) / max(k, 1)
        return [replace(r, time_s=elapsed) for r in results]
