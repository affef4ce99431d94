"""small_gicp backend: `small_gicp.align` with a KdTree of the target built once per target (set_target).

Registration type ICP (point-to-point) or GICP. Point-to-plane variants are refused: on z = 0 lane
clouds every normal is vertical, so PLANE_ICP returns the initial pose unchanged. GICP estimates
per-point covariances (target once per target, source once per register call). `threads` is passed to
every call (KdTree construction, covariances, alignment).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lanebench.errors import require
from lanebench.registration.library import Aligned, LibraryBackend, import_library

REGISTRATION_TYPES = ("ICP", "GICP")


def check_registration_type(kind: str) -> None:
    """Refuse anything but ICP / GICP with a one-line ConfigError."""
    require(
        "PLANE" not in kind.upper(),
        "backend.registration_type",
        f"{kind!r} is point-to-plane, which fails on flat (z = 0) lane clouds: every normal is vertical, so it "
        "returns the initial pose unchanged; use ICP or GICP",
    )
    require(kind in REGISTRATION_TYPES, "backend.registration_type", f"{kind!r} is not supported here; use ICP or GICP")


@dataclass
class SmallGicp(LibraryBackend):
    """small_gicp ICP / GICP with a reused target KdTree."""

    name: str = "small_gicp"
    registration_type: str = "ICP"
    threads: int = 1
    num_neighbors: int = 20  # GICP covariance neighbourhood
    _sg: Any = field(init=False, repr=False)
    _target: Any = field(init=False, repr=False)
    _tree: Any = field(init=False, repr=False)

    def __post_init__(self) -> None:
        check_registration_type(self.registration_type)
        require(self.threads >= 1, "backend.threads", f"must be >= 1, got {self.threads}")
        super().__post_init__()
        self._sg = import_library("small_gicp", "small_gicp", self.name)

    def _cloud(self, points: np.ndarray) -> tuple[Any, Any]:
        """A small_gicp PointCloud of Nx3 points and its KdTree (covariances set for GICP)."""
        cloud = self._sg.PointCloud(points)
        tree = self._sg.KdTree(cloud, num_threads=self.threads)
        if self.registration_type == "GICP":
            self._sg.estimate_covariances(cloud, tree, num_neighbors=self.num_neighbors, num_threads=self.threads)
        return cloud, tree

    def _prepare(self, target: np.ndarray) -> None:
        self._target, self._tree = self._cloud(target)

    def _source(self, source: np.ndarray) -> Any:
        if self.registration_type == "GICP":
            return self._cloud(source)[0]
        return self._sg.PointCloud(source)

    def _align(self, source: Any, init: np.ndarray) -> Aligned:
        s = self.settings
        result = self._sg.align(
            self._target,
            source,
            self._tree,
            init_T_target_source=init,
            registration_type=self.registration_type,
            max_correspondence_distance=s.max_correspondence_distance,
            num_threads=self.threads,
            max_iterations=s.max_iterations,
            rotation_epsilon=s.rotation_tolerance,
            translation_epsilon=s.translation_tolerance,
        )
        # small_gicp reports the 0-based index of its last iteration.
        iterations = int(result.iterations) + 1
        return Aligned(np.asarray(result.T_target_source), iterations=iterations, converged=bool(result.converged))
