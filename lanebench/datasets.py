"""Resolve the `dataset` config group to a validated Recording (built-in synthetic or a folder)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from lanebench.errors import ConfigError, require
from lanebench.recording import Recording, load_recording


def synthetic_config(world: DictConfig | dict[str, Any]) -> Any:
    """SyntheticConfig from the `dataset.world` mapping; unknown keys are a config error."""
    from lanebench.world.generate import SyntheticConfig

    values = OmegaConf.to_container(world, resolve=True) if isinstance(world, DictConfig) else dict(world)
    assert isinstance(values, dict)
    fields = {f.name: f for f in dataclasses.fields(SyntheticConfig)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f"dataset.world.{unknown[0]}", f"unknown key (known: {', '.join(sorted(fields))})")
    converted = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
    try:
        return SyntheticConfig(**converted)
    except (TypeError, ValueError) as exc:
        raise ConfigError("dataset.world", str(exc)) from None


def load_dataset(cfg: DictConfig) -> Recording:
    """The Recording a `dataset` config names, generating (and caching) a synthetic one if asked."""
    kind = cfg.kind
    if kind == "folder":
        require(bool(cfg.path), "dataset.path", "give the recording folder: dataset=folder dataset.path=/some/recording")
        return load_recording(Path(str(cfg.path)).expanduser())
    if kind == "synthetic":
        from lanebench.world.generate import cached_recording

        cache = Path(str(cfg.cache_dir)).expanduser()
        return load_recording(cached_recording(synthetic_config(cfg.world), cache))
    raise ConfigError("dataset.kind", f"unknown dataset kind {kind!r} (expected 'synthetic' or 'folder')")
