"""Resolve the `dataset` config group to a validated Recording (built-in synthetic or a folder)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from lanebench.errors import ConfigError, require
from lanebench.recording import Recording, load_recording


def synthetic_config(world: DictConfig | dict[str, Any]) -> Any:
    """SyntheticConfig from the `dataset.world` mapping (its preset filling the keys left null); bad keys or
    values name dataset.world.<key>."""
    from lanebench.world.generate import SyntheticConfig
    from lanebench.world.presets import apply_preset

    values = OmegaConf.to_container(world, resolve=True) if isinstance(world, DictConfig) else dict(world)
    assert isinstance(values, dict)
    try:
        return SyntheticConfig.from_dict(apply_preset({str(k): v for k, v in values.items()}))
    except ConfigError as exc:
        raise ConfigError(f"dataset.world.{exc.key}", exc.problem) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError("dataset.world", str(exc)) from None


def load_dataset(cfg: DictConfig, *, progress: bool = True) -> Recording:
    """The Recording a `dataset` config names, generating (and caching) a synthetic one if asked."""
    rec = _load(cfg, progress=progress)
    rec.strict = bool(cfg.get("strict", False))
    return rec


def _load(cfg: DictConfig, *, progress: bool) -> Recording:
    kind = cfg.kind
    if kind == "folder":
        require(bool(cfg.path), "dataset.path", "give the recording folder: dataset=folder dataset.path=/some/recording")
        return load_recording(Path(str(cfg.path)).expanduser())
    if kind == "synthetic":
        from lanebench.world.generate import cached_recording

        cache = Path(str(cfg.cache_dir)).expanduser()
        frames = None if cfg.get("max_frames") is None else int(cfg.max_frames)  # generate only the frames the run reads
        return load_recording(cached_recording(synthetic_config(cfg.world), cache, progress=progress, frames=frames))
    raise ConfigError("dataset.kind", f"unknown dataset kind {kind!r} (expected 'synthetic' or 'folder')")
