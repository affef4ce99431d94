"""The registration protocol every ICP backend implements, and the result record it returns."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from lanebench.geometry import matrix_to_pose, se2_matrix


@dataclass(frozen=True)
class RegistrationResult:
    """Outcome of one registration (like Open3D's RegistrationResult), always finite.

    `transformation` maps source (vehicle-frame) points into the target (world) frame.
    `nn_rmse` is over all source points against the whole target (the paper's score);
    `inlier_rmse` and `fitness` only count pairs within the max correspondence distance.
    `iterations` is -1 when the library does not report it (Open3D).
    """

    transformation: np.ndarray
    nn_rmse: float
    inlier_rmse: float
    fitness: float
    iterations: int
    converged: bool
    time_s: float

    @property
    def pose(self) -> np.ndarray:
        """(x, y, yaw) of the transformation."""
        return matrix_to_pose(self.transformation)

    @classmethod
    def from_pose(cls, pose: np.ndarray, **numbers: float | int | bool) -> RegistrationResult:
        return cls(transformation=se2_matrix(*pose), **numbers)  # type: ignore[arg-type]


@dataclass(frozen=True)
class IcpSettings:
    """Knobs shared by every backend, so comparisons run on identical problems."""

    max_iterations: int = 30
    max_correspondence_distance: float = 0.10  # metres
    translation_tolerance: float = 1e-4  # metres; converged when an update moves less
    rotation_tolerance: float = 1e-4  # radians


class Registration(Protocol):
    """An ICP backend: set the target (map ROI) once, then register a source from K starts."""

    name: str

    def set_map(self, cloud: np.ndarray) -> None:
        """Declare the Mx2 world cloud every following target is a subset of (its scoring index is built once)."""
        ...

    def set_target(self, target: np.ndarray) -> None:
        """Use Mx2 world points as the target of the following registrations."""
        ...

    def register(self, source: np.ndarray, initial_poses: np.ndarray) -> list[RegistrationResult]:
        """Align Nx2 source points from each of the Kx3 initial poses; one result per pose."""
        ...
