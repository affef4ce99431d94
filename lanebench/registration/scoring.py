"""The shared scoring of final poses, and the closed-form 2-D point-to-point step both ICP and scoring use.

Every backend's final poses go through `score_poses`: NN RMSE over all source points, inlier RMSE and
fitness (pairs within the max correspondence distance), computed with the same nearest index, so that
backends are compared (and the localizer picks among starts) on equal terms. Libraries that report no
convergence get it from `p2p_step` here: a pose is converged when one more point-to-point step, from
the shared correspondences, would move it less than the tolerances.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lanebench.registration.base import IcpSettings, RegistrationResult
from lanebench.registration.nearest import NearestIndex


@dataclass(frozen=True)
class LocalSource:
    """A vehicle-frame source in an index's local units, with the per-point terms every step reuses."""

    s: np.ndarray  # (N,) complex64 points
    moments: np.ndarray  # (3, N) float32 rows x, y, |s|^2
    conj: np.ndarray  # (N,) complex64 conj(s)

    @classmethod
    def of(cls, source: np.ndarray, scale: float) -> LocalSource:
        src = np.asarray(source, dtype=np.float64).reshape(-1, 2) / scale
        s = (src[:, 0] + 1j * src[:, 1]).astype(np.complex64)
        moments = np.stack([src[:, 0], src[:, 1], src[:, 0] ** 2 + src[:, 1] ** 2]).astype(np.float32)
        return cls(s=s, moments=moments, conj=np.conj(s))


def squared_norm(r: np.ndarray) -> np.ndarray:
    """|r|^2 of complex64 residuals as float32 (no square root, no complex temporaries)."""
    sq = r.view(np.float32)
    sq = sq * sq
    return sq[..., 0::2] + sq[..., 1::2]


def p2p_step(src: LocalSource, rot: np.ndarray, w: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form weighted point-to-point update of K poses from their residuals.

    `rot` (K,) unit complex rotations of the current poses, `w` (K, N) float32 weights and `r` (K, N)
    complex64 residuals (nearest target minus transformed source). Returns (rotation step, translation
    step, weight sum): the new pose is rot' = step * rot, t' = t + translation step. Written in residual
    form so float32 inputs stay accurate at the fixed point. The sums are elementwise products reduced
    along each row (numpy's pairwise summation), not matmuls: no BLAS, so no BLAS thread pool (whose
    threaded gemv stalls under CPU contention) and each start's arithmetic is independent of the batch.
    Their order is part of the result: a start that slides along a line ends where round-off lets it, and
    the lowest NN RMSE among starts can change with it.
    """
    weight = w.sum(axis=1).astype(np.float64)
    moments = (w[:, None, :] * src.moments[None]).sum(axis=2).astype(np.float64)  # sum w s (x, y), sum w |s|^2
    wr = r * w
    sum_r = wr.sum(axis=1).astype(np.complex128)  # sum w r
    wr *= src.conj
    sum_rs = wr.sum(axis=1).astype(np.complex128)  # sum w r conj(s)
    inv = 1.0 / np.maximum(weight, 1e-12)
    u_bar = rot * (moments[:, 0] + 1j * moments[:, 1]) * inv  # weighted mean of the rotated source
    r_bar = sum_r * inv
    m = moments[:, 2] - weight * (u_bar.real**2 + u_bar.imag**2) + np.conj(rot) * sum_rs - weight * r_bar * np.conj(u_bar)
    mag = np.abs(m)
    d_rot = np.where(mag > 0, m, 1.0) / np.where(mag > 0, mag, 1.0)
    d_t = r_bar + (1.0 - d_rot) * u_bar
    return d_rot, d_t, weight


def local_poses(index: NearestIndex, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit complex rotations, complex local translations) of Kx3 world poses."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    t = (poses[:, :2] - index.origin) / index.scale
    return np.exp(1j * poses[:, 2]), t[:, 0] + 1j * t[:, 1]


def world_poses(index: NearestIndex, rot: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Kx3 world poses (x, y, yaw) of local rotations and translations."""
    xy = index.origin + index.scale * np.column_stack([t.real, t.imag])
    return np.column_stack([xy, np.angle(rot)])


def residuals(index: NearestIndex, src: LocalSource, rot: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(K, N) complex64 residuals, nearest target point minus transformed source, of K local poses."""
    p = rot.astype(np.complex64)[:, None] * src.s[None, :]
    p += t.astype(np.complex64)[:, None]
    r = index.nearest_local(p)  # a new array: the residual is formed in it
    r -= p
    return r


def score_poses(
    index: NearestIndex,
    source: np.ndarray | LocalSource,
    poses: np.ndarray,
    settings: IcpSettings,
    *,
    iterations: np.ndarray | list[int] | None,
    converged: np.ndarray | list[bool] | None,
    time_s: float,
) -> list[RegistrationResult]:
    """Result records for K final world poses, scored the same way for every backend.

    `iterations` / `converged` as reported by the backend; None where the library reports no
    convergence: then converged means one more shared point-to-point step would stay within the
    tolerances, and iterations is -1 (unknown). A pose with fewer than 3 pairs within the max
    correspondence distance is never converged, whatever the backend says.
    """
    src = source if isinstance(source, LocalSource) else LocalSource.of(source, index.scale)
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    k = len(poses)
    if len(src.s) == 0:
        iters = [-1] * k if iterations is None else [int(i) for i in iterations]
        conv = [False] * k if converged is None else [bool(c) for c in converged]
        return [
            RegistrationResult.from_pose(
                p, nn_rmse=float("inf"), inlier_rmse=float("inf"), fitness=0.0, iterations=i, converged=c, time_s=time_s
            )
            for p, i, c in zip(poses, iters, conv, strict=True)
        ]
    rot, t = local_poses(index, poses)
    r = residuals(index, src, rot, t)
    d2 = squared_norm(r).astype(np.float64) * index.scale**2
    inl = d2 < settings.max_correspondence_distance**2
    n_in = inl.sum(axis=1)
    rmse = np.sqrt(d2.mean(axis=1))
    inlier_rmse = np.where(n_in > 0, np.sqrt(np.where(inl, d2, 0.0).sum(axis=1) / np.maximum(n_in, 1)), np.inf)
    fitness = n_in / d2.shape[1]
    if converged is None:
        d_rot, d_t, _ = p2p_step(src, rot, inl.astype(np.float32), r)
        converged = (
            (n_in >= 3)
            & (np.abs(d_t) * index.scale < settings.translation_tolerance)
            & (np.abs(np.angle(d_rot)) < settings.rotation_tolerance)
        )
    iters = np.full(k, -1) if iterations is None else np.asarray(iterations)
    conv = np.asarray(converged, bool) & (n_in >= 3)  # nothing to align is never convergence
    return [
        RegistrationResult.from_pose(
            poses[j],
            nn_rmse=float(rmse[j]),
            inlier_rmse=float(inlier_rmse[j]),
            fitness=float(fitness[j]),
            iterations=int(iters[j]),
            converged=bool(conv[j]),
            time_s=time_s,
        )
        for j in range(k)
    ]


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
    """Result record for one final pose (see `score_poses`)."""
    return score_poses(index, source, pose, settings, iterations=[iterations], converged=[converged], time_s=time_s)[0]
