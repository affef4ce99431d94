"""Turn Hydra/OmegaConf nodes into the typed settings dataclasses, naming bad keys."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

from omegaconf import DictConfig, OmegaConf

from lanebench.errors import ConfigError

T = TypeVar("T")


def config_dir() -> str:
    """The shipped configs (wheel install) or the repository's top-level conf/ (source, editable)."""
    packaged = Path(__file__).resolve().parent / "conf"
    if (packaged / "config.yaml").is_file():
        return str(packaged)
    return str(Path(__file__).resolve().parent.parent / "conf")


def safe_dirname(overrides: str) -> str:
    """A job folder name from Hydra's override_dirname: no path separators, bounded length."""
    name = overrides.replace("/", "_").replace("\\", "_") or "default"
    if len(name) > 120:
        name = f"{name[:100]}-{hashlib.sha256(name.encode()).hexdigest()[:12]}"
    return name


def register_resolvers() -> None:
    """OmegaConf resolvers the configs use (idempotent; needed before Hydra composes)."""
    if not OmegaConf.has_resolver("lanebench_dirname"):
        OmegaConf.register_new_resolver("lanebench_dirname", safe_dirname)


def config_fingerprint(cfg: DictConfig) -> str:
    """Digest of everything that determines a run's results (display-only settings excluded)."""
    data = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(data, dict)
    data.pop("resume", None)
    data.get("logging", {}).pop("progress", None)
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


def completed_summary(out_dir: Path, fingerprint: str) -> dict[str, Any] | None:
    """The metrics.json of a finished run of the same config in out_dir, else None (resume)."""
    path = out_dir / "metrics.json"
    if not path.is_file():
        return None
    try:
        summary = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return summary if summary.get("config_fingerprint") == fingerprint else None


def compose(overrides: Sequence[str] = ()) -> DictConfig:
    """The composed run config for these overrides, without starting a Hydra app (experiments)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    register_resolvers()
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        return hydra_compose(config_name="config", overrides=list(overrides))


def to_dataclass(cls: type[T], node: DictConfig | dict[str, Any] | None, prefix: str, *, ignore: tuple[str, ...] = ()) -> T:
    """Build dataclass `cls` from a mapping; unknown keys and wrong types raise ConfigError."""
    values: Any = OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else dict(node or {})
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    kwargs: dict[str, Any] = {}
    for key, value in values.items():
        if key in ignore:
            continue
        if key not in names:
            raise ConfigError(f"{prefix}.{key}", f"unknown key (known: {', '.join(sorted(names))})")
        hint = hints[key]
        if dataclasses.is_dataclass(hint):
            kwargs[key] = to_dataclass(hint, value, f"{prefix}.{key}")  # type: ignore[arg-type]
        else:
            kwargs[key] = _coerce(hint, value, f"{prefix}.{key}")
    return cls(**kwargs)


def _coerce(hint: Any, value: Any, key: str) -> Any:
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(key, f"must be a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"must be a string, got {value!r}")
        return value
    if isinstance(value, list):
        return tuple(value)
    return value
