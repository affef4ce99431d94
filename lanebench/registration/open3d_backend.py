"""Open3D backend: legacy `registration_icp`, point-to-point, on the clouds embedded at z = 0.

Run once per initial pose. Open3D rebuilds its KD-tree of the target in every call and parallelises
with TBB over all cores (`OMP_NUM_THREADS` has no effect; restrict the process's CPU affinity to pin
it). It stops on relative fitness / RMSE changes, not on pose steps, and reports neither iterations nor
convergence: `converged` comes from the shared fixed-point check and `iterations` is -1.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lanebench.registration.library import Aligned, LibraryBackend, import_library


@dataclass
class Open3dIcp(LibraryBackend):
    """Open3D point-to-point ICP; `relative_fitness` / `relative_rmse` are its own stopping criteria."""

    name: str = "open3d"
    relative_fitness: float = 1e-6
    relative_rmse: float = 1e-6
    _o3d: Any = field(init=False, repr=False)
    _target: Any = field(init=False, repr=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        self._o3d = import_library("open3d", "open3d", self.name)
        reg = self._o3d.pipelines.registration
        self._estimation = reg.TransformationEstimationPointToPoint()
        self._criteria = reg.ICPConvergenceCriteria(
            relative_fitness=self.relative_fitness, relative_rmse=self.relative_rmse, max_iteration=self.settings.max_iterations
        )

    def _cloud(self, points: np.ndarray) -> Any:
        """An Open3D point cloud of Nx3 points."""
        return self._o3d.geometry.PointCloud(self._o3d.utility.Vector3dVector(points))

    def _prepare(self, target: np.ndarray) -> None:
        self._target = self._cloud(target)

    def _source(self, source: np.ndarray) -> Any:
        return self._cloud(source)

    def _align(self, source: Any, init: np.ndarray) -> Aligned:
        result = self._o3d.pipelines.registration.registration_icp(
            source, self._target, self.settings.max_correspondence_distance, init, self._estimation, self._criteria
        )
        return Aligned(np.asarray(result.transformation))
