"""Turn Hydra/OmegaConf nodes into the typed settings dataclasses, naming bad keys."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import re
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

from omegaconf import Container, DictConfig, OmegaConf

from lanebench.errors import ConfigError, require
from lanebench.frame_cache import LIMIT_MB
from lanebench.lanemap import check_colours
from lanebench.recording import recording_fingerprint

T = TypeVar("T")


def config_dir() -> str:
    """The shipped configs (wheel install) or the repository's top-level conf/ (source, editable)."""
    packaged = Path(__file__).resolve().parent / "conf"
    if (packaged / "config.yaml").is_file():
        return str(packaged)
    return str(Path(__file__).resolve().parent.parent / "conf")


def safe_dirname(overrides: str) -> str:
    """A job folder name from Hydra's override_dirname: a readable prefix (paths cut to their last part, no
    separators, bounded length) plus a short hash of the exact overrides, so no two combinations share a folder."""
    if not overrides:
        return "default"
    readable = re.sub(r"[^A-Za-z0-9=,.+_-]", "_", re.sub(r"=[^,=]*/([^,/=]*)", r"=\1", overrides))[:120]
    return f"{readable}-{hashlib.sha256(overrides.encode()).hexdigest()[:8]}"


def register_resolvers() -> None:
    """OmegaConf resolvers the configs use (idempotent; needed before Hydra composes)."""
    if not OmegaConf.has_resolver("lanebench_dirname"):
        OmegaConf.register_new_resolver("lanebench_dirname", safe_dirname)


@functools.cache
def code_version() -> str:
    """Digest of lanebench's own source files. A run's results follow the code as much as the config: without
    it an experiment rerun after a change reused the finished runs of the code before (two of session 10's
    tables held such runs: the rectangle at 30 fps without odometry 96.7 % where that code gives 94.8 %)."""
    digest = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:16]


def config_fingerprint(cfg: DictConfig) -> str:
    """Digest of everything that determines a run's results (display-only settings excluded): the config, a
    folder recording's files and lanebench's code (`code_version`)."""
    data = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(data, dict)
    data["code"] = code_version()
    data.pop("resume", None)
    data.get("logging", {}).pop("progress", None)
    dataset = data.get("dataset", {})
    if dataset.get("kind") == "folder" and dataset.get("path"):  # a synthetic recording is determined by its config
        dataset["files"] = recording_fingerprint(Path(str(dataset["path"])).expanduser())
        dataset.pop("cache_dir", None)  # where map features are cached changes no result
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
    values = {k: OmegaConf.to_container(v, resolve=True) if isinstance(v, Container) else v for k, v in values.items()}
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    kwargs: dict[str, Any] = {}
    for key, value in values.items():
        if key in ignore:
            continue
        name = f"{prefix}.{key}" if prefix else str(key)
        if key not in names:
            raise ConfigError(name, f"unknown key (known: {', '.join(sorted(names))})")
        hint = hints[key]
        if dataclasses.is_dataclass(hint):
            require(isinstance(value, dict), name, f"must be a mapping, got {value!r}")
            kwargs[key] = to_dataclass(hint, value, name)  # type: ignore[arg-type]
        else:
            kwargs[key] = _coerce(hint, value, name)
    return cls(**kwargs)


def _coerce(hint: Any, value: Any, key: str) -> Any:
    """`value` checked against type `hint`: bools are bools, integers integral, numbers finite, tuples of the right length."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        if len(options) == 1:
            return _coerce(options[0], value, key)
        for option in options:  # e.g. float | str: the first type the value fits
            try:
                return _coerce(option, value, key)
            except ConfigError:
                continue
        raise ConfigError(key, f"must be {' or '.join(_type_name(o) for o in options)}, got {value!r}")
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(key, f"must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        require(len(value) == len(args), key, f"must be a list of {len(args)} values, got {list(value)!r}")
        return tuple(_coerce(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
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
        if not math.isfinite(value):
            raise ConfigError(key, f"must be a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"must be a string, got {value!r}")
        return value
    if isinstance(value, list):
        return tuple(value)
    return value


def _type_name(hint: Any) -> str:
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(hint, str(hint))


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """Top-level knobs of a run."""

    seed: int = 0
    resume: bool = True


@dataclasses.dataclass(frozen=True)
class DatasetSettings:
    """The `dataset` group apart from the synthetic world (checked as SyntheticConfig)."""

    kind: str = "synthetic"
    path: str | None = None
    cache_dir: str = ""
    max_frames: int | None = None  # only the first N frames
    strict: bool = False  # an unreadable frame stops the run instead of being flagged
    frame_cache: bool | str = "auto"  # decoded frames shared by a sweep's jobs (lanebench.frame_cache)
    frame_cache_mb: float = LIMIT_MB  # all frame caches together; the oldest go first

    def __post_init__(self) -> None:
        require(self.max_frames is None or self.max_frames >= 1, "dataset.max_frames", f"must be >= 1, got {self.max_frames}")
        choices = (True, False, "auto")
        require(self.frame_cache in choices, "dataset.frame_cache", f"must be auto, true or false, got {self.frame_cache!r}")
        require(self.frame_cache_mb >= 0, "dataset.frame_cache_mb", f"must be >= 0, got {self.frame_cache_mb}")


@dataclasses.dataclass(frozen=True)
class InitSettings:
    """How the first frame starts (the `localizer` keys outside LocalizerSettings)."""

    init: str = "recording"
    initial_pose: tuple[float, float, float] | None = None
    init_perturbation: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        choices = ("recording", "groundtruth", "global")
        require(self.init in choices, "localizer.init", f"must be one of {', '.join(choices)}, got {self.init!r}")


@dataclasses.dataclass(frozen=True)
class ExtractorSettings:
    """The `extractor` keys outside the onboard / aerial settings."""

    lane_width: float | None = None
    marking_width: float | str | None = None  # metres, or auto / null: measured on the map when a knob needs it
    classes: tuple[str, ...] | str = "auto"  # marking colours: auto (paper: white; robust: white and yellow) or a list
    scale_frames: int = 10
    scale: float | str = 1.0  # extractor.onboard.scale: a factor or 'auto'
    mount: str | None = None  # None: each localizer's default; fixed | estimated

    def __post_init__(self) -> None:
        mounts = (None, "fixed", "estimated")
        require(self.mount in mounts, "extractor.mount", f"must be null, 'fixed' or 'estimated', got {self.mount!r}")
        require(self.lane_width is None or self.lane_width > 0, "extractor.lane_width", f"must be > 0, got {self.lane_width}")
        mw = self.marking_width
        require(
            mw in (None, "auto") or (isinstance(mw, float) and mw > 0),
            "extractor.marking_width",
            f"must be > 0 or auto, got {mw!r}",
        )
        if isinstance(self.classes, str):
            require(self.classes == "auto", "extractor.classes", f"must be auto or a list of colours, got {self.classes!r}")
        else:
            check_colours(self.classes, "extractor.classes")
        require(self.scale_frames >= 1, "extractor.scale_frames", f"must be >= 1, got {self.scale_frames}")
        scale_ok = self.scale == "auto" or (isinstance(self.scale, float) and self.scale > 0)
        require(scale_ok, "extractor.onboard.scale", f"must be > 0 or 'auto', got {self.scale!r}")


@dataclasses.dataclass(frozen=True)
class LoggingSettings:
    """The `logging` group."""

    rerun: bool = True
    map_image: bool = True
    jpeg_quality: int = 80
    progress: bool = True
    image_every: int = 1

    def __post_init__(self) -> None:
        require(1 <= self.jpeg_quality <= 100, "logging.jpeg_quality", f"must be within [1, 100], got {self.jpeg_quality}")
        require(self.image_every >= 1, "logging.image_every", f"must be >= 1, got {self.image_every}")


@dataclasses.dataclass(frozen=True)
class BackendKnobs:
    """Every knob any ICP backend takes, with its type (lanebench.registration.make_backend interprets them)."""

    name: str = "custom"
    max_iterations: int = 50
    max_correspondence_distance: float = 0.05
    translation_tolerance: float = 1.0e-4
    rotation_tolerance: float = 1.0e-4
    nearest: str = "lookup"
    cell: float | None = None
    robust: str = "none"
    robust_scale: float = 0.02
    trim_ratio: float = 1.0
    voxel_size: float | None = None
    max_points_per_voxel: int = 20
    kernel: float | None = None
    threads: int = 1
    relative_fitness: float = 1.0e-6
    relative_rmse: float = 1.0e-6
    registration_type: str = "ICP"
    num_neighbors: int = 20


def validate(cfg: DictConfig) -> None:
    """Check the types and ranges of every value of a composed run config once, before anything runs.

    Integers must be integral, numbers finite, lists of the right length; the groups that become
    settings dataclasses later (bev, extractor.onboard/aerial, localizer, metrics) are checked the same
    way here, so a bad value is one ConfigError naming its key whichever stage would have used it.
    """
    from lanebench.camera import BevSpec
    from lanebench.features.aerial import AerialSettings
    from lanebench.features.onboard import OnboardSettings
    from lanebench.localizers import SHARED_KEYS, LocalizerSettings, PFSettings, RobustSettings
    from lanebench.metrics import SuccessCriteria
    from lanebench.scale import TAPE, resolve
    from lanebench.world.generate import SyntheticConfig
    from lanebench.world.presets import apply_preset

    cfg, _ = resolve(cfg, TAPE)  # knobs left auto are checked at their tape values (the recording sets them later)
    init_keys = ("init", "initial_pose", "init_perturbation")
    to_dataclass(RunSettings, {"seed": cfg.seed, "resume": cfg.resume}, "")
    to_dataclass(DatasetSettings, cfg.dataset, "dataset", ignore=("world",))
    if cfg.dataset.get("kind") == "synthetic":
        try:
            to_dataclass(SyntheticConfig, apply_preset(_plain(cfg.dataset.world, ())), "dataset.world")
        except ConfigError as exc:  # SyntheticConfig's own range checks name the bare field
            key = exc.key if exc.key.startswith("dataset.world") else f"dataset.world.{exc.key}"
            raise ConfigError(key, exc.problem) from None
    to_dataclass(BevSpec, cfg.bev, "bev")
    scale = cfg.extractor.onboard.get("scale", 1.0)
    to_dataclass(ExtractorSettings, {**_plain(cfg.extractor, ("onboard", "aerial")), "scale": scale}, "extractor")
    to_dataclass(OnboardSettings, cfg.extractor.onboard, "extractor.onboard", ignore=("scale",)).validate()
    to_dataclass(AerialSettings, cfg.extractor.aerial, "extractor.aerial").validate()
    method = {"robust": RobustSettings, "pf": PFSettings}.get(str(cfg.localizer.get("name")), LocalizerSettings)
    to_dataclass(method, cfg.localizer, "localizer", ignore=SHARED_KEYS).validate()
    from_contrast = cfg.localizer.get("glare_from_contrast", False)
    require(isinstance(from_contrast, bool), "localizer.glare_from_contrast", f"must be true or false, got {from_contrast!r}")
    to_dataclass(InitSettings, {k: cfg.localizer.get(k) for k in init_keys if cfg.localizer.get(k) is not None}, "localizer")
    to_dataclass(BackendKnobs, cfg.backend, "backend")
    to_dataclass(LoggingSettings, cfg.logging, "logging")
    to_dataclass(SuccessCriteria, cfg.metrics.success, "metrics.success").validate()


def _plain(node: DictConfig, drop: tuple[str, ...]) -> dict[str, Any]:
    values = OmegaConf.to_container(node, resolve=True)
    assert isinstance(values, dict)
    return {str(k): v for k, v in values.items() if k not in drop}
