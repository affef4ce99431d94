"""ICP backends behind one protocol; `make_backend` builds the one a config names.

custom (lanebench's batched 2-D ICP), open3d, kiss_icp and small_gicp all take the same IcpSettings,
return the same RegistrationResult and are scored by the same shared `score_poses`. Library backends
import their library lazily (at construction): a missing one is a one-line ConfigError.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from lanebench.errors import require
from lanebench.registration.base import IcpSettings, Registration, RegistrationResult
from lanebench.registration.custom import ROBUST_KERNELS, CustomIcp

__all__ = ["BACKENDS", "CustomIcp", "IcpSettings", "Registration", "RegistrationResult", "make_backend"]

BACKENDS = ("custom", "open3d", "kiss_icp", "small_gicp")


def _opt(cfg: Any, key: str, default: Any) -> Any:
    """cfg[key] from a mapping (dict, DictConfig) or attribute-style config; `default` when absent or null."""
    value = cfg.get(key, None) if isinstance(cfg, Mapping) else getattr(cfg, key, None)
    return default if value is None else value


def _req(cfg: Any, key: str) -> Any:
    """A required config value."""
    value = _opt(cfg, key, None)
    require(value is not None, f"backend.{key}", "is required")
    return value


def _positive(cfg: Any, key: str, default: float | None) -> float | None:
    """An optional positive float knob (null keeps `default`)."""
    value = _opt(cfg, key, None)
    if value is None:
        return default
    require(float(value) > 0, f"backend.{key}", f"must be > 0, got {value}")
    return float(value)


def _threads(cfg: Any) -> int:
    """The `threads` knob (>= 1)."""
    threads = int(_opt(cfg, "threads", 1))
    require(threads >= 1, "backend.threads", f"must be >= 1, got {threads}")
    return threads


def make_backend(cfg: Any, map_resolution: float) -> Registration:
    """Backend from a config mapping with `name`, ICP settings and backend-specific keys.

    `map_resolution` (metres per map pixel) is the default raster cell of lookup indices; knobs still `auto`
    (a config not resolved against a recording) take their tape values.
    """
    from lanebench.scale import at_tape_scale

    cfg = at_tape_scale(cfg, "backend")
    name = str(_req(cfg, "name"))
    require(name in BACKENDS, "backend.name", f"unknown backend {name!r} (available: {', '.join(BACKENDS)})")
    settings = IcpSettings(
        max_iterations=int(_req(cfg, "max_iterations")),
        max_correspondence_distance=float(_req(cfg, "max_correspondence_distance")),
        translation_tolerance=float(_req(cfg, "translation_tolerance")),
        rotation_tolerance=float(_req(cfg, "rotation_tolerance")),
    )
    require(settings.max_iterations >= 1, "backend.max_iterations", f"must be >= 1, got {settings.max_iterations}")
    require(settings.max_correspondence_distance > 0, "backend.max_correspondence_distance", "must be > 0")
    require(settings.translation_tolerance >= 0 and settings.rotation_tolerance >= 0, "backend.tolerance", "must be >= 0")
    nearest = str(_opt(cfg, "nearest", "lookup"))
    require(nearest in ("lookup", "kdtree"), "backend.nearest", f"must be 'lookup' or 'kdtree', got {nearest!r}")
    cell = _positive(cfg, "cell", float(map_resolution))
    common: dict[str, Any] = {"settings": settings, "nearest": nearest, "cell": cell}
    if name == "custom":
        robust = str(_opt(cfg, "robust", "none"))
        require(robust in ROBUST_KERNELS, "backend.robust", f"must be one of {', '.join(ROBUST_KERNELS)}, got {robust!r}")
        trim = float(_opt(cfg, "trim_ratio", 1.0))
        require(0.0 < trim <= 1.0, "backend.trim_ratio", f"must be within (0, 1], got {trim}")
        scale = _positive(cfg, "robust_scale", 0.02)
        return CustomIcp(**common, robust=robust, robust_scale=scale, trim_ratio=trim)
    if name == "open3d":
        from lanebench.registration.open3d_backend import Open3dIcp

        return Open3dIcp(
            **common,
            relative_fitness=float(_opt(cfg, "relative_fitness", 1e-6)),
            relative_rmse=float(_opt(cfg, "relative_rmse", 1e-6)),
        )
    if name == "kiss_icp":
        from lanebench.registration.kiss_icp_backend import KissIcp

        return KissIcp(
            **common,
            voxel_size=_positive(cfg, "voxel_size", None),
            max_points_per_voxel=int(_opt(cfg, "max_points_per_voxel", 20)),
            kernel=_positive(cfg, "kernel", None),
            threads=_threads(cfg),
        )
    from lanebench.registration.small_gicp_backend import SmallGicp, check_registration_type

    kind = str(_opt(cfg, "registration_type", "ICP")).upper()
    check_registration_type(kind)
    return SmallGicp(**common, registration_type=kind, threads=_threads(cfg), num_neighbors=int(_opt(cfg, "num_neighbors", 20)))
