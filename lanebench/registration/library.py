"""Shared plumbing of the library backends (Open3D, KISS-ICP, small_gicp): one class, three small hooks.

A library backend embeds the 2-D clouds at z = 0 in a local frame centred on the target (so the
libraries' 3-D solvers see metre-scale coordinates), runs its library once per initial pose, projects
each 4x4 result back to SE(2) and scores all final poses with the shared `score_poses` against the
same nearest index the custom backend uses. Libraries are imported lazily, at construction: a missing
one is a one-line ConfigError naming the package to pip-install.
"""

from __future__ import annotations

import importlib
import time
from dataclasses import dataclass, field, replace
from types import ModuleType
from typing import Any

import numpy as np

from lanebench.errors import ConfigError
from lanebench.registration.base import IcpSettings, RegistrationResult
from lanebench.registration.nearest import NearestIndex, TargetCache, centroid, opencv_single_thread
from lanebench.registration.scoring import score_poses


def import_library(module: str, package: str, backend: str) -> ModuleType:
    """Import `module` or raise a one-line ConfigError telling which package to install."""
    try:
        return importlib.import_module(module)
    except ImportError as err:  # includes a missing system library (open3d without libusb)
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        problem = f"backend {backend!r} needs the {package!r} package: pip install {package} ({reason})"
        raise ConfigError("backend.name", problem) from err


@dataclass(frozen=True)
class PlanarFrame:
    """The z = 0 embedding of world points and SE(2) poses in a local 3-D frame centred at `origin`."""

    origin: np.ndarray  # world (x, y) of the local origin

    def cloud(self, world: np.ndarray) -> np.ndarray:
        """Nx3 float64 local points (z = 0) of Nx2 world points."""
        out = np.zeros((len(world), 3))
        out[:, :2] = np.asarray(world, dtype=np.float64) - self.origin
        return out

    def embed(self, pose: np.ndarray) -> np.ndarray:
        """4x4 local transform (vehicle -> local) of a world pose (x, y, yaw)."""
        c, s = np.cos(pose[2]), np.sin(pose[2])
        m = np.eye(4)
        m[:2, :2] = [[c, -s], [s, c]]
        m[:2, 3] = np.asarray(pose[:2], dtype=np.float64) - self.origin
        return m

    def project(self, m: np.ndarray) -> np.ndarray:
        """World pose (x, y, yaw) of a 4x4 local transform, dropping z, roll and pitch."""
        return np.array([m[0, 3] + self.origin[0], m[1, 3] + self.origin[1], np.arctan2(m[1, 0], m[0, 0])])


def planar_source(source: np.ndarray) -> np.ndarray:
    """Nx3 float64 (z = 0) of an Nx2 vehicle-frame source."""
    out = np.zeros((len(source), 3))
    out[:, :2] = source
    return out


@dataclass(frozen=True)
class Aligned:
    """A library's answer for one start: the 4x4 local transform and what it says about convergence."""

    transformation: np.ndarray
    iterations: int | None = None  # None: not reported by the library
    converged: bool | None = None


@dataclass
class LibraryBackend:
    """Base of the library backends: embedding, target caching, looping over starts and shared scoring."""

    settings: IcpSettings = field(default_factory=IcpSettings)
    nearest: str = "lookup"  # index used for the shared scoring
    cell: float = 0.005
    name: str = "library"
    _cache: TargetCache = field(init=False, repr=False)
    _frame: PlanarFrame = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._cache = TargetCache(self.nearest, self.cell, 2.0 * self.settings.max_correspondence_distance)

    @property
    def index(self) -> NearestIndex:
        return self._cache.index

    def set_map(self, cloud: np.ndarray) -> None:
        self._cache.set_map(cloud)

    def set_target(self, target: np.ndarray) -> None:
        if self._cache.update(target):
            tgt = np.asarray(target, dtype=np.float64).reshape(-1, 2)
            self._frame = PlanarFrame(centroid(tgt))
            self._prepare(self._frame.cloud(tgt))

    def register(self, source: np.ndarray, initial_poses: np.ndarray) -> list[RegistrationResult]:
        start = time.perf_counter()
        index = self.index
        src = np.asarray(source, dtype=np.float64).reshape(-1, 2)
        init = np.asarray(initial_poses, dtype=np.float64).reshape(-1, 3)
        poses = init.copy()
        iterations: list[int] | None = []
        converged: list[bool] | None = []
        if len(src) >= 3:
            prepared = self._source(planar_source(src))
            answers = [self._align(prepared, self._frame.embed(p)) for p in init]
            for j, a in enumerate(answers):
                if np.all(np.isfinite(a.transformation)):
                    poses[j] = self._frame.project(a.transformation)
            reported = all(a.iterations is not None for a in answers)
            iterations = [int(a.iterations) for a in answers] if reported else None  # type: ignore[arg-type]
            reported = all(a.converged is not None for a in answers)
            converged = [bool(a.converged) and bool(np.all(np.isfinite(a.transformation))) for a in answers] if reported else None
        else:
            iterations, converged = [0] * len(init), [False] * len(init)
        with opencv_single_thread():
            results = score_poses(index, src, poses, self.settings, iterations=iterations, converged=converged, time_s=0.0)
        elapsed = (time.perf_counter() - start) / max(len(init), 1)
        return [replace(r, time_s=elapsed) for r in results]

    def _prepare(self, target: np.ndarray) -> None:
        """Build the library's target structures from Mx3 local points."""
        raise NotImplementedError

    def _source(self, source: np.ndarray) -> Any:
        """The library's form of the Nx3 source, built once per register() call."""
        return source

    def _align(self, source: Any, init: np.ndarray) -> Aligned:
        """Align the prepared source from a 4x4 local initial transform."""
        raise NotImplementedError
