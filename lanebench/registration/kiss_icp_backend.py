"""KISS-ICP backend: `Registration.align_points_to_map` on a `VoxelHashMap` filled with the ROI.

Point-to-point with KISS-ICP's Geman-McClure robust kernel, on the clouds embedded at z = 0. Its
nearest-neighbour search only looks into the 27 voxels around a point, so the voxel size should be at
least the max correspondence distance (null = equal to it). Voxels keep the first
`max_points_per_voxel` points they receive: the ROI is shuffled (seeded) before insertion so every
voxel keeps a spatially even subset.

Threads: KISS-ICP fixes TBB's parallelism for the whole process when the first `Registration` is
built (a static `tbb::global_control`). Later backends asking for another count would silently run
with the first one, so that is refused; change `threads` in a new process.

The library runs one iteration per call here: that costs one Python round trip per iteration but
lets the backend stop on the shared translation / rotation tolerances (KISS-ICP's own criterion is
the norm of the mixed 6-D step) and report honest iteration counts and convergence.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lanebench.errors import require
from lanebench.registration.library import Aligned, LibraryBackend, import_library

_PROCESS_THREADS: list[int] = []  # the TBB parallelism KISS-ICP fixed in this process, once set


@dataclass
class KissIcp(LibraryBackend):
    """KISS-ICP point-to-point with its robust kernel (`kernel` null = max correspondence distance / 9)."""

    name: str = "kiss_icp"
    voxel_size: float | None = None
    max_points_per_voxel: int = 20
    kernel: float | None = None
    threads: int = 1
    _kiss: Any = field(init=False, repr=False)
    _map: Any = field(init=False, repr=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        s = self.settings
        self.voxel_size = s.max_correspondence_distance if self.voxel_size is None else float(self.voxel_size)
        # KISS-ICP's own convention: max correspondence distance = 3 sigma, kernel = sigma / 3.
        self.kernel = s.max_correspondence_distance / 9.0 if self.kernel is None else float(self.kernel)
        require(self.voxel_size > 0, "backend.voxel_size", f"must be > 0, got {self.voxel_size}")
        require(self.kernel > 0, "backend.kernel", f"must be > 0, got {self.kernel}")
        require(self.max_points_per_voxel >= 1, "backend.max_points_per_voxel", "must be >= 1")
        require(self.threads >= 1, "backend.threads", f"must be >= 1, got {self.threads}")
        require(
            not _PROCESS_THREADS or _PROCESS_THREADS[0] == self.threads,
            "backend.threads",
            f"KISS-ICP already fixed this process to {_PROCESS_THREADS[0] if _PROCESS_THREADS else 0} thread(s) "
            f"at its first use; {self.threads} needs a new process",
        )
        self._kiss = import_library("kiss_icp", "kiss-icp", self.name)
        mapping = import_library("kiss_icp.mapping", "kiss-icp", self.name)
        registration = import_library("kiss_icp.registration", "kiss-icp", self.name)
        self._voxel_map_type = mapping.VoxelHashMap
        self._step = registration.Registration(max_num_iterations=1, convergence_criterion=0.0, max_num_threads=self.threads)
        if not _PROCESS_THREADS:
            _PROCESS_THREADS.append(self.threads)

    def _prepare(self, target: np.ndarray) -> None:
        span = float(np.ptp(target[:, :2], axis=0).max()) if len(target) else 1.0
        self._map = self._voxel_map_type(
            voxel_size=float(self.voxel_size), max_distance=10.0 * span + 10.0, max_points_per_voxel=self.max_points_per_voxel
        )
        self._map.add_points(target[np.random.default_rng(0).permutation(len(target))])

    def _align(self, source: Any, init: np.ndarray) -> Aligned:
        s = self.settings
        pose = init
        for i in range(s.max_iterations):
            new = np.asarray(self._step.align_points_to_map(source, self._map, pose, s.max_correspondence_distance, self.kernel))
            step = np.linalg.solve(pose, new)  # the update in the vehicle frame
            pose = new
            angle = np.arctan2(step[1, 0], step[0, 0])
            if np.linalg.norm(step[:3, 3]) < s.translation_tolerance and abs(angle) < s.rotation_tolerance:
                return Aligned(pose, iterations=i + 1, converged=True)
        return Aligned(pose, iterations=s.max_iterations, converged=False)
