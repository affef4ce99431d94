"""ICP backends behind one protocol; `make_backend` builds the one a config names."""

from __future__ import annotations

from typing import Any

from lanebench.errors import require
from lanebench.registration.base import IcpSettings, Registration, RegistrationResult
from lanebench.registration.custom import CustomIcp

__all__ = ["CustomIcp", "IcpSettings", "Registration", "RegistrationResult", "make_backend"]


def make_backend(cfg: Any, map_resolution: float) -> Registration:
    """Backend from a config mapping with `name`, ICP settings and backend-specific keys.

    `map_resolution` (metres per map pixel) is the default raster cell of lookup indices.
    """
    settings = IcpSettings(
        max_iterations=int(cfg.max_iterations),
        max_correspondence_distance=float(cfg.max_correspondence_distance),
        translation_tolerance=float(cfg.translation_tolerance),
        rotation_tolerance=float(cfg.rotation_tolerance),
    )
    require(settings.max_iterations >= 1, "backend.max_iterations", f"must be >= 1, got {settings.max_iterations}")
    require(settings.max_correspondence_distance > 0, "backend.max_correspondence_distance", "must be > 0")
    if cfg.name == "custom":
        require(cfg.nearest in ("lookup", "kdtree"), "backend.nearest", f"must be 'lookup' or 'kdtree', got {cfg.nearest!r}")
        cell = map_resolution if cfg.cell is None else float(cfg.cell)
        require(cell > 0, "backend.cell", f"must be > 0, got {cell}")
        return CustomIcp(settings=settings, nearest=str(cfg.nearest), cell=cell)
    require(False, "backend.name", f"unknown backend {cfg.name!r} (available: custom)")
    raise AssertionError  # unreachable: require raised
